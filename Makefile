# Two entry points a new user needs: `make demo` and `make test`.
# Each creates the virtual environment on first use and installs torch==2.13.0
# (the CPU wheel) before the rest, so pip never pulls a CUDA build.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint results robustness figures rl-results grid grid-references checks bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[dev,grid]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m train demo --out runs/demo

# How the benchmark's and the stress scenarios' runs are dispatched: Ray tasks on a local Ray of
# two CPUs; on a cluster: make results RUNS_ON="--engine ray --address ray://head:10001" (with
# runs/ on a file system every node sees); without Ray: RUNS_ON="--engine processes --workers 2".
RUNS_ON ?= --engine ray --workers 2

# docs/results.md: the benchmark (experiments.study). Trains every run of its plan that results/study
# lacks (an interrupted run resumes), chooses the references on validation, evaluates on test once,
# rewrites the tables and figures. About 2.5 hours on 2 cores from nothing.
results: $(STAMP)
	$(PY) -m experiments.study results --runs results/study --out docs/results.md --figures docs/figures --commit $(RUNS_ON)

# docs/robustness.md: stress scenarios of the benchmark's trained controllers (experiments.study.robustness);
# reuses the runs of `make results` under results/study and trains the missing ones.
robustness: $(STAMP)
	$(PY) -m experiments.study robustness --task paper-v1 --topologies watts_strogatz square_lattice --runs results/study $(RUNS_ON)
	$(PY) -m experiments.study robustness --task paper-v1 --topologies erdos_renyi complete --perturbed-io-steps euler --runs results/study $(RUNS_ON)
	$(PY) -m experiments.study robustness --task effort-v1 --topologies watts_strogatz --gain-iterations 8 --gain-restarts 2 --runs results/study $(RUNS_ON)

# The paper-reproduction figures under docs/figures from runs/results (missing paper runs are trained).
figures: $(STAMP)
	$(PY) -m experiments.paper figures --runs runs/results --out docs/figures

# The RL table of docs/rl.md and docs/figures/rl_learning_curves.png: trains every MAPPO / IPPO
# run of the plan that runs/rl lacks (about 5 minutes each), reads the direct runs of runs/results.
rl-results: $(STAMP)
	$(PY) -m experiments.paper rl-results --runs runs/rl --direct-runs runs/results --out docs/rl.md --figures docs/figures

# The grid studies of docs/grids.md: references, directly trained controllers and the passivity
# bound on each grid task (one process; about 40 minutes per 100-epoch task on 2 cores; the load, fluctuation
# and case118 tables were made with 60 epochs per run), then MAPPO.
grid: $(STAMP)
	$(PY) -m experiments.grid.droop
	for task in grid39-trip-v1 grid39pub-trip-v1; do \
		$(PY) -m experiments.grid.control --task $$task --json runs/grid/$$task.json --figures docs/figures || exit 1; \
	done
	for task in grid39-load-v1 grid39-fluct-v1 grid118-trip-v1; do \
		$(PY) -m experiments.grid.control --task $$task --epochs 60 --json runs/grid/$$task.json --figures docs/figures || exit 1; \
	done
	$(PY) -m experiments.grid.rl --json runs/grid/rl-grid39-trip-v1.json
	$(MAKE) grid-references

# Stronger references, pH beside a droop channel, and the stress scenarios (docs/grid_references.md
# and docs/grid_stress.md; hours on one core, case118 the longest). Each task's numbers and
# trained policies are committed under results/grid/: a task whose file and policies are there is
# not trained again (one whose policies are missing is retrained at its recorded learning rates,
# --restore), and the two --render commands alone rewrite the tables.
GRID_STRESS_TASKS := grid39-trip-v1 grid39-load-v1 grid39-fluct-v1 grid39pub-trip-v1 grid118-trip-v1
grid-references: $(STAMP)
	$(PY) -m experiments.grid.references --page docs/grid_references.md
	for task in $(GRID_STRESS_TASKS); do \
		epochs=100; [ $$task = grid118-trip-v1 ] && epochs=60; \
		if [ ! -f results/grid/$$task.json ]; then \
			$(PY) -m experiments.grid.droop_ph --task $$task --epochs $$epochs || exit 1; \
		elif [ ! -d results/grid/policies/$$task ]; then \
			$(PY) -m experiments.grid.droop_ph --restore $$task || exit 1; \
		fi; \
		grep -q '"extra"' results/grid/$$task.json || \
			$(PY) -m experiments.grid.droop_ph --stress $$task || exit 1; \
	done
	$(PY) -m experiments.grid.droop_ph --render docs/grid_references.md --render-stress docs/grid_stress.md

# Checks of the guarantee and of the references, printed (docs/ph_policy.md quotes them).
checks: $(STAMP)
	$(PY) -m experiments.checks.discrete_inequality
	$(PY) -m experiments.checks.l2_gain --seeds 1 --horizon 8 --iterations 3 --agents 6

# Speed and memory figures quoted in docs/ (printed, never asserted).
bench: $(STAMP)
	$(PY) benchmarks/env_throughput.py --threads 1
	$(PY) benchmarks/policy_step.py
	$(PY) benchmarks/kernels.py --profile
	$(PY) benchmarks/train_speed.py
	$(PY) benchmarks/rl_throughput.py

# The documentation site (mkdocs + mkdocstrings, API pages from the docstrings) into site/; the
# docs extra is installed on first use. --strict: any warning fails the build.
.PHONY: docs
docs: $(STAMP)
	$(PY) -c "import mkdocs, mkdocstrings_handlers.python" 2>/dev/null || $(PY) -m pip install --quiet -e ".[docs]"
	$(PY) -m mkdocs build --strict --site-dir site

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

# The tests but the slow ones (about a minute on 2 cores); `make test` runs them all.
test-fast: lint
	$(PY) -m pytest -m "not slow"

test: lint
	$(PY) -m pytest

clean:
	rm -rf $(VENV) runs
