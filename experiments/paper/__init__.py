"""The paper-reproduction figures (``make figures``) and the RL page (``make rl-results``).

Built on the trainers of :mod:`train`; nothing here is needed to train or to use a policy. The
benchmark tables of docs/results.md are :mod:`experiments.study` (``make results``).
"""
