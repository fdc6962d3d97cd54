"""The training engine's machinery, below :mod:`c2f.train`: a run's state and how it starts or
resumes (:mod:`~c2f.engine.run`), the processes of a distributed job, seeding and RNG states
(:mod:`~c2f.engine.processes`), freezing and the optimiser (:mod:`~c2f.engine.optim`), and
starting from trained weights (:mod:`~c2f.engine.initialise`). Nothing here imports the
deployment, study or command-line wings."""
