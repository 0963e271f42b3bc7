"""The study of the paper's claims: the Monte Carlo experiment, the tuning rule and its tuners, the stability
analysis, the robustness sweeps, the claim table and the report that regenerates docs/REPRODUCTION.md."""
