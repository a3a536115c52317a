"""DiscreteESC (paper 000) on an analytic lever-arm map: slow walking, then fast walking.

Runs the paper's parameters (a = 2, gamma = -10, omega = 0.55 rad/iteration, h = 0.5) on
J(L) = 30 + 0.004*(L - L*)^2 (EMG area per 3 gait cycles; L* = 23 cm slow, 22 cm fast, paper 000
§V-A), with the lever's travel 17-25 cm and 0.001 cm resolution, and compares the stepper
structure with the conventional one (Choi et al. 2002). Saves examples/output/esc_discrete.png.

    python examples/esc_discrete.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from esc_testbed.esc import DiscreteESC  # noqa: E402

OUT = Path(__file__).resolve().parent / "output"
N_ITER, SWITCH = 2400, 1200  # ESC iterations (3 gait cycles each), speed change at SWITCH


def optimum(k: int) -> float:
    return 23.0 if k < SWITCH else 22.0


def run(structure: str, theta0: float):
    esc = DiscreteESC(theta0, 2.0, -10.0, 0.55, 0.5, bounds=(17.0, 25.0), quantum=0.001, structure=structure)
    rng = np.random.default_rng(0)
    theta, position, J = [], [], []
    for k in range(N_ITER):
        p = esc.ask()[0]
        j = 30.0 + 0.004 * (p - optimum(k)) ** 2 + 0.002 * rng.standard_normal()
        esc.tell(j)
        theta.append(esc.theta[0])
        position.append(p)
        J.append(j)
    return np.array(theta), np.array(position), np.array(J)


def main() -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    k = np.arange(N_ITER)
    for structure, theta0, color in (("stepper", 19.0, "tab:red"), ("stepper", 25.0, "tab:orange"),
                                     ("conventional", 19.0, "tab:blue")):
        theta, position, J = run(structure, theta0)
        ax1.plot(k, position, color=color, alpha=0.15, lw=0.5)
        ax1.plot(k, theta, color=color, label=f"{structure}, L0 = {theta0:g} cm")
        ax2.plot(k, J, color=color, lw=0.5)
    ax1.plot(k, [optimum(i) for i in k], "k--", label="optimum L*")
    ax1.set_ylabel("lever arm L (cm)")
    ax1.legend(loc="lower right", fontsize=8)
    ax2.set_ylabel("J (EMG area, 3 cycles)")
    ax2.set_xlabel("ESC iteration k")
    fig.suptitle("DiscreteESC, paper 000 parameters (a=2, γ=−10, ω=0.55, h=0.5)")
    fig.tight_layout()
    path = OUT / "esc_discrete.png"
    fig.savefig(path, dpi=120)
    return path


if __name__ == "__main__":
    print(main())
