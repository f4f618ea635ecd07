"""Coverage verification (paper Sec. III): failure probability of a URLLC user's mobility region.

Modules: ``region`` (mobility discs, street regions), ``proposals`` (uniform, LSTM-MDN mixture,
defensive mixture, failure-aware), ``estimators`` (uniform MC, IS, PIS = Algorithm 1, exact,
continuous-time), ``guide`` (the failure-aware guide), ``kernels`` (the estimators' compiled loops), ``predictor`` (LSTM-MDN, streaming state, checkpoints), ``train`` (dataset from
the TrajectoryStore, split by user, baselines), ``qpred`` (the q_pred sources: constant velocity,
the LSTM-MDN table), ``check`` (the coverage check of a step), ``cases`` (which users and UAVs a step
checks), ``verify`` / ``commands`` (``twin verify``, ``twin train-predictor``), ``demo``. See
docs/COVERAGE.md.
"""
