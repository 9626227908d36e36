"""The held-out study of ``docs/held-out.md``: why the model's map loses to the handcrafted one
where it does on the six leave-one-environment-out runs of ``make sweep``, and which label-free
levers (a post-hoc map from the model's and the handcrafted (VaR, CVaR) to the deployed pair,
no retraining) pass the three bars of ``riskcvar.report.ood``.

Each step reads what the steps before it wrote into the work folder WORK (default
``outputs/heldout``); SWEEP is the sweep's folder (``logs/sweeps/ood``):

    python -m experiments.heldout cache logs/sweeps/ood outputs/heldout     # cache/<env>.pkl
    python -m experiments.heldout check-cache logs/sweeps/ood outputs/heldout  # (optional)
    python -m experiments.heldout cells outputs/heldout          # cells.parquet
    python -m experiments.heldout features outputs/heldout   # features_by_env.npz, relative.parquet
    python -m experiments.heldout diag logs/sweeps/ood outputs/heldout      # diagnostic_tables.md
    python -m experiments.heldout grid outputs/heldout           # grid.pkl
    python -m experiments.heldout levers logs/sweeps/ood outputs/heldout    # lever_tables/
    python -m experiments.heldout table outputs/heldout          # levers.md
    python -m experiments.heldout robust logs/sweeps/ood outputs/heldout    # robust.md
    python -m experiments.heldout id-check logs/sweeps/ood outputs/heldout  # id_check.md

or all of them in that order: ``python -m experiments.heldout all logs/sweeps/ood
outputs/heldout``. Every file is written atomically (``riskcvar.io.files``).
"""
