"""Peak internal force of the drifted expert episode over several seeds, for one WBCConfig variant.

    python docs/analysis/closed_chain_sweep.py '{"closed_chain_servo_kp_scale": 0.03, "closed_chain_servo_kv_scale": 0.03,
        "adm": {"damping_n_s_per_m": 30.0, "deadband_n": 1.0}}' 0,1,2,3,4 [carrying|handover_kitchen] [adm|noadm]

The first argument holds ``WBCConfig`` fields (``adm``: ``AdmittanceConfig`` fields) applied to the
*stiff* preset (the controller before session 10), so ``'{}'`` is that controller and the example
above is the ``compliant`` default. One line per run: the variant, then per seed (seed, success,
failure, peak ‖f_int‖ [N], p95 of ‖f_int‖ while the chain is closed [N]). Legged, drift 3 cm/s per
arm, as ``hclm-experiment compliance`` (``compliance_trial``); ~15 s per carrying episode.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np

import hclm_lerobot.scripts.experiment as ex
from hclm_lerobot.wbc.controller import WBCConfig


def main() -> None:
    kw = json.loads(sys.argv[1])
    seeds = [int(s) for s in sys.argv[2].split(",")]
    task = sys.argv[3] if len(sys.argv) > 3 else "carrying"
    adm = (sys.argv[4] != "noadm") if len(sys.argv) > 4 else True
    base = WBCConfig().with_closed_chain("stiff")
    if "adm" in kw:
        kw["admittance"] = replace(base.admittance, **kw.pop("adm"))
    wbc = replace(base, **kw)
    res = []
    for s in seeds:
        r = ex.compliance_trial(task, adm, s, 0.03, "legged", wbc=wbc)
        f = np.array(r["f_int_n"])
        p95 = round(float(np.percentile(f[f > 0], 95)), 1) if (f > 0).any() else 0.0
        res.append((s, r["success"], r["failure"], round(r["peak_internal_force_n"], 1), p95))
    print(sys.argv[1], task, "adm" if adm else "noadm", res, "max peak", max(x[3] for x in res),
          "successes", sum(x[1] for x in res), flush=True)


if __name__ == "__main__":
    main()
