"""The paper pipeline: run plans, tables and figures of ``docs/``.

``make results``, ``make figures`` and ``make rl-results`` run it; it is built on the trainers of
:mod:`train`, and nothing here is needed to train or to use a policy.
"""
