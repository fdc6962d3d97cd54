"""Experiments about the paper: its reported numbers as data (:mod:`~c2f.study.paper`), the
accuracy study and its claims with intervals and verdicts (:mod:`~c2f.study.accuracy`,
:mod:`~c2f.study.claims`, :mod:`~c2f.study.intervals`), the baselines it compares against
(:mod:`~c2f.study.baselines`), the latency, FLOP, training-speed and runtime benchmarks
(:mod:`~c2f.study.bench`, :mod:`~c2f.study.runtimes`), the SfM check of the renderer
(:mod:`~c2f.study.sfm_check`), and the cache of trained runs that notebooks, tests and studies
share (:mod:`~c2f.study.cache`, keyed by :mod:`~c2f.study.code_version`)."""
