"""The paper pipeline: run plans, tables and figures of ``docs/`` (``make results``, ``make figures``,
``make rl-results``), built on the trainers of :mod:`train`. Nothing here is needed to train or to
use a policy.
"""
