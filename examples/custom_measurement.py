"""Add a measurement model without editing the core: any linear sensor y = H [x; v] + noise.

Here agent sensors read the first position coordinate and a blend of the second position
coordinate and its velocity. The model is data (``MeasurementConfig(model="linear", H=...)``);
the fused kernel evaluates it for the plant and for every sigma point of the three UKFs.
"""

from __future__ import annotations

import os

import mas_rukf_env as mre

QUICK = bool(os.environ.get("MAS_RUKF_EXAMPLES_QUICK"))

H = [[1.0, 0.0, 0.0, 0.0], [0.0, 0.5, 0.5, 0.0]]
cfg = mre.get_scenario(
    "default/uncertain-dynamics",
    measurement=mre.MeasurementConfig(model="linear", H=H, R_true=[1e-2, 1e-2]),
    plant__horizon=5.0 if QUICK else 50.0,
)
for est in ("fixed:2,1", "rukf"):
    res = mre.simulate(cfg, est, seed=0)
    print(
        f"{est:10s} diverged={res.diverged} true RMSE 0-{cfg.plant.horizon:g} s = "
        f"{res.window_rms('rmse', 0.0, cfg.plant.horizon):.3f} m"
    )
