"""The experiments of ``occplan reproduce``: specs as data, one runner, one report module.

* :mod:`~stages.experiment.steps`: the content-addressed step memo (a step reruns only when
  its call, its inputs' content or its resolved configs changed);
* :mod:`~stages.experiment.spec`: :class:`~stages.experiment.spec.Experiment`, what an
  experiment is made of (sequences, rows, drives, ablation variants), and the two shipped
  specs, Table 1 (``make reproduce-table1``) and the ablations (``make reproduce-ablations``);
* :mod:`~stages.experiment.runner`: runs a spec, step after step, through the functions the
  subcommands call;
* :mod:`~stages.experiment.report`: the Markdown the runner writes besides the tables.
"""
