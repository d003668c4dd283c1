site_name: ph-kuramoto
site_description: >-
  Neural distributed port-Hamiltonian controllers on Kuramoto networks and power grids, as
  PettingZoo, Gymnasium and TorchRL environments.
docs_dir: docs
site_dir: site
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Environments:
      - The environments: env.md
      - Environment reference: env_reference.md
      - Tasks: tasks.md
  - Controllers:
      - The pH controller: ph_policy.md
      - What the guarantee covers: certificate.md
      - Policies in TorchRL: policies.md
  - Training:
      - Direct training: training.md
      - RL (MAPPO / IPPO): rl.md
  - Power grids:
      - Grid environments: grids.md
      - The swing model and its data: grid_model.md
      - "Results: grid39-trip-v1": grid_results.md
      - "Results: other grid tasks": grid_results_tasks.md
      - "Stronger references and stress": grid_references.md
      - "Stress on the kept policies": grid_stress.md
  - Benchmark:
      - Results: results.md
      - Running the benchmark: study.md
      - "Every column: effort-v1": results_effort-v1.md
      - "Every column: phase-v1": results_phase-v1.md
      - "Every column: paper-v1": results_paper-v1.md
      - "Every column: paper-v1-certified": results_paper-v1-certified.md
      - "Checks: paper-v1-certified": results_paper-v1-certified_checks.md
      - Robustness: robustness.md
      - "Robustness: paper-v1 on watts_strogatz": robustness_paper-v1_watts_strogatz.md
      - "Robustness: paper-v1 on square_lattice": robustness_paper-v1_square_lattice.md
      - "Robustness: paper-v1 on erdos_renyi": robustness_paper-v1_erdos_renyi.md
      - "Robustness: paper-v1 on complete": robustness_paper-v1_complete.md
  - Performance:
      - Scaling with N: performance.md
      - Throughput: throughput.md
  - API:
      - kuramoto_env: api/kuramoto_env.md
      - ph_policy: api/ph_policy.md
      - train: api/train.md

theme:
  name: mkdocs

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # the docstrings give types in the signatures, not in the Args sections
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
