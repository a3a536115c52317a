"""StateDitherESC (paper 002) maximising an analytic soleus response, step by step.

Each perturbed step: a 0.3 s perturbation region at 1 kHz in which the ankle dorsiflexes 0 -> 0.2
rad; the response S = 1 - 50*(Q_d - Q*)^2 (+3.75 % noise) peaks at Q* = 0.10 rad, then 0.14 rad
after step 50. Saves examples/output/esc_state_dither.png.

    python examples/esc_state_dither.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from esc_testbed.esc import StateDitherESC  # noqa: E402

OUT = Path(__file__).resolve().parent / "output"
DT, Q_SWEEP = 0.001, np.linspace(0.0, 0.2, 300, endpoint=False)
N_STEPS, SWITCH = 100, 50


def main() -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    fig, ax = plt.subplots(figsize=(9, 4))
    for theta0, color in ((0.02, "tab:red"), (0.20, "tab:blue")):
        esc = StateDitherESC(theta0, alpha_p=0.02, omega=2 * np.pi / 0.2, k_theta=0.1, k_h=5.0, k_d=0.0005,
                             beta=2.0, bounds=(0.0, 0.25), maximize=True)
        magnitudes, samples = [], []
        for step in range(N_STEPS):
            q_star = 0.10 if step < SWITCH else 0.14
            qd = esc.theta[0]
            for q in Q_SWEEP:
                s = (1.0 - 50.0 * (qd - q_star) ** 2) * (1.0 + 0.0375 * rng.standard_normal())
                esc.observe(s, q, DT)
                qd = esc.q_d
                samples.append(qd)
            esc.tell()
            magnitudes.append(esc.ask()[0])
        x = np.arange(len(samples)) / len(Q_SWEEP)
        ax.plot(x, samples, color=color, alpha=0.2, lw=0.5)
        ax.step(np.arange(1, N_STEPS + 1), magnitudes, color=color, where="post", label=f"median Q_d, θ0 = {theta0}")
    ax.plot([0, SWITCH, SWITCH, N_STEPS], [0.10, 0.10, 0.14, 0.14], "k--", label="optimum Q*")
    ax.set_xlabel("perturbed step")
    ax.set_ylabel("perturbation magnitude (rad)")
    ax.legend(fontsize=8)
    ax.set_title("StateDitherESC, paper 002 eq. (2) (gains chosen for this map)")
    fig.tight_layout()
    path = OUT / "esc_state_dither.png"
    fig.savefig(path, dpi=120)
    return path


if __name__ == "__main__":
    print(main())
