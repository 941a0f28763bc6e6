"""Add a fault model without editing the core: a new multiplicative uncertainty profile plus
lossy links and missing measurements, all as configuration data.

Delta_i(t) = amp_i sin(freq_i t + phase_i) scales agent i's lumped errors (Eq. 10/11 x (1 + Delta_i));
link dropouts hold the last received neighbour value; measurement dropouts skip the update.
"""

from __future__ import annotations

import os

import mas_rukf_env as mre

QUICK = bool(os.environ.get("MAS_RUKF_EXAMPLES_QUICK"))

# a slow, strong uncertainty on every channel
profile = [(0.6, 0.25, 0.5 * i) for i in range(6)]
cfg = mre.get_scenario(
    "default/uncertain-dynamics",
    fault=mre.FaultConfig(mode="uncertainty", uncertainty=profile, link_dropout_prob=0.2),
    measurement__dropout_prob=0.1,
    plant__horizon=5.0 if QUICK else 50.0,
)
for est in ("fixed:2,1", "rukf"):
    res = mre.simulate(cfg, est, seed=1)
    print(
        f"{est:10s} diverged={res.diverged} true RMSE 0-{cfg.plant.horizon:g} s = "
        f"{res.window_rms('rmse', 0.0, cfg.plant.horizon):.3f} m"
    )
