"""PerturbationESC (paper 001, Table I) tuning knee and ankle Kp on analytic prosthesis maps.

Per joint J = w*s*(C/Kp)^2 + (1 - w)/(Kp - Kp_bar)^2 (eqs. (15)-(16), with the quasi-steady
error of eq. (40), C fitted to eq. (53)); the tracking error rises 30 % at t = 300 s (faster
walking). As in the paper's analysis (Proposition 1) the amplitude detector's filters are left
out: an 8th-order Butterworth LPF at 0.35 Hz lags the 0.2 Hz dither by ~175 deg, which inverts the
error term's gradient (see esc/README.md). Saves examples/output/esc_perturbation.png.

    python examples/esc_perturbation.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from esc_testbed.esc import JointObjective, PerturbationESC  # noqa: E402
from esc_testbed.esc.perturbation import PAPER001_ANKLE, PAPER001_KNEE  # noqa: E402

OUT = Path(__file__).resolve().parent / "output"
FS = 10.0  # Hz, tells
DURATION, SWITCH = 600.0, 300.0  # s
C_DEG = np.array([26.09, 2.40])  # knee, ankle: fitted to paper 001 eq. (53)
JOINTS = (JointObjective(7.0, 0.3, 0.01), JointObjective(17.0, 0.5, 1.0))


def main() -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    params = [PAPER001_KNEE, PAPER001_ANKLE]
    esc = PerturbationESC(
        [2.3, 7.0], a=[p["a"] for p in params], omega=[p["omega"] for p in params], k=[p["k"] for p in params],
        omega_h=[p["omega_h"] for p in params], omega_l=[p["omega_l"] for p in params], dt=1.0 / FS,
        bounds=[(1.6, 7.0), (4.0, 17.0)],
    )
    n = int(DURATION * FS)
    t = np.arange(n) / FS
    theta, J = np.empty((n, 2)), np.empty((n, 2))
    for i in range(n):
        kp = esc.ask()
        gain = 1.0 if t[i] < SWITCH else 1.3
        j_err = (gain * C_DEG / kp) ** 2  # quasi-steady J_err, eq. (40)
        J[i] = [joint(je, k) for joint, je, k in zip(JOINTS, j_err, kp)]
        esc.tell(J[i])
        theta[i] = esc.theta
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for col, name in enumerate(("knee", "ankle")):
        axes[0, col].plot(t, theta[:, col], "tab:red")
        axes[0, col].axvline(SWITCH, color="k", ls="--")
        axes[0, col].set_ylabel(f"Kp {name}")
        axes[1, col].plot(t, J[:, col], "tab:blue", lw=0.7)
        axes[1, col].set_ylabel(f"J {name}")
        axes[1, col].set_xlabel("time (s)")
    fig.suptitle("PerturbationESC, paper 001 Table I; error +30 % at the dashed line")
    fig.tight_layout()
    path = OUT / "esc_perturbation.png"
    fig.savefig(path, dpi=120)
    return path


if __name__ == "__main__":
    print(main())
