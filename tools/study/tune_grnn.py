"""Find a stable GRNN gain set by a reproducible grid search (tools.study.tune with GRNN's defaults).

The defaults reproduce outer_loop/gains/grnn_stable.toml: from the paper's
(66), vary the adaptation rate b3, the initial width rho_hat(0) and the
soft-saturation gain b1; feasible means no divergence, also at 2x b3. b1 also
sets the law's PD-equivalent part (near r = 0 the law is ECPD with
K_d = b1 b2 and K_p = b1 b2 alpha; the printed set makes it exactly ECPD's
(68)), so the winner is flown again with the network off (Phi_hat = 0,
b3 = b4 = b5 = 0) and both scores are recorded: the difference is what the
network itself contributes.

    python -m tools.study.tune_grnn --scenario lab --seeds 3 --out outer_loop/gains/grnn_stable.toml
"""
from __future__ import annotations

import sys

from tools.study.tune import main as tune_main, score_all

DEFAULT_GRID = ["b1=1.5,2.0,2.5", "b3=0.5,1.0,2.0", "init_rho=1.0,3.0"]


def network_off(values: dict, order: list[str], args, experiments, seeds, objective: float) -> str:
    frozen = dict(values, b3=0.0, b4=0.0, b5=0.0, init_weight_range=0.0)
    (j_frozen, _), = score_all([frozen], args.vehicle, args.scenario, experiments, seeds,
                               workers=1, desc="network off", control_rate_hz=args.control_rate)
    return (f" The same set with the network off (Phi_hat = 0, b3 = b4 = b5 = 0) scores {j_frozen:.5f} m: "
            f"the network's own share is {j_frozen - objective:.5f} m.")


def main(argv: list[str] | None = None) -> int:
    return tune_main(argv, default_grid=DEFAULT_GRID, default_margin_key="b3", report=network_off)


if __name__ == "__main__":
    sys.exit(main())
