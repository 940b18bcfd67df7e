"""Where in frequency the legged carry's internal force lives (100 Hz, every WBC tick).

    python docs/analysis/force_spectrum.py [stiff|compliant] [drift m/s]

Runs the drifted carrying expert (seed 0, legged, with admittance) and prints, over the carry
(10–19 s), the RMS per frequency band of the internal force's component along the line between
the two F/T frames (the squeeze of the rod, [N]) and of each base's displacement along that line
([mm], detrended). Session 10: with the stiff chain the force's largest band is 4–6 Hz (the trot's
footfall rate), where the bases move only 1–1.5 mm.
"""

from __future__ import annotations

import sys

import numpy as np

import hclm_lerobot.scripts.experiment as ex
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.wbc.admittance import grasp_matrix, internal_wrench
from hclm_lerobot.wbc.controller import WBCConfig

BANDS_HZ = ((0, 1), (1, 3), (3, 4), (4, 6), (6, 10), (10, 20), (20, 50))


def band_rms(t: np.ndarray, x: np.ndarray, dt: float) -> list[float]:
    """RMS of the cubic-detrended ``x`` per band of BANDS_HZ (Parseval over the one-sided FFT)."""
    x = x - np.polyval(np.polyfit(t, x, 3), t)
    spec = np.abs(np.fft.rfft(x))
    freq = np.fft.rfftfreq(len(x), dt)
    return [float(np.sqrt((spec[(freq >= lo) & (freq < hi)] ** 2).sum() * 2) / len(x)) for lo, hi in BANDS_HZ]


def main() -> None:
    chain = sys.argv[1] if len(sys.argv) > 1 else "stiff"
    rate = float(sys.argv[2]) if len(sys.argv) > 2 else 0.03
    s = Session(SessionConfig(task="carrying", locomotion="legged", render_cameras=False,
                              wbc=WBCConfig().with_closed_chain(chain)))
    s.reset(0)
    c = s.controller
    rows = []
    tick = c.tick

    def logged_tick():
        info = tick()
        if c.shared_object is not None:
            obj, _ = s.scene.prop_pose(c.shared_object)
            ft = np.stack([s.scene.ft_frame(i)[0] for i in range(2)])
            w = np.stack([c.wrist_wrench_world(i) for i in range(2)])
            f_int = internal_wrench(grasp_matrix(ft - obj), w.reshape(-1)).reshape(2, 6)
            u = (ft[1] - ft[0]) / np.linalg.norm(ft[1] - ft[0])
            rows.append([s.time_s, f_int[0, :3] @ u, s.scene.base_pose(0)[0] @ u, s.scene.base_pose(1)[0] @ u])
        return info

    c.tick = logged_tick
    ex.run_drifted_expert(s, "carrying", rate)
    r = np.array(rows)
    m = (r[:, 0] > 10) & (r[:, 0] < 19)
    dt = s.wbc_config.tick_dt_s
    print(f"{chain}, drift {rate} m/s: success {s.outcome.success}; bands [Hz] {BANDS_HZ}")
    print("  squeeze force RMS [N]   ", np.round(band_rms(r[m, 0], r[m, 1], dt), 2).tolist())
    for i in range(2):
        print(f"  base {i} axial RMS [mm]  ", np.round(np.array(band_rms(r[m, 0], r[m, 2 + i], dt)) * 1e3, 2).tolist())
    s.close()


if __name__ == "__main__":
    main()
