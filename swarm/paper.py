"""The paper's Fig. 5 figures, the one copy every table and plot compares with (docs/design.md §6)."""

PAPER_COVERAGE_S = {"circle": 11.6, "zone": 15.6}  # implied by the paper's delay-robustness figures (D = 0)
# coverage-time increase over D = 0, percent, at total comm delay D (s)
PAPER_DELAY_PCT = {("circle", 0.2): 3.8, ("zone", 0.2): 5.5, ("circle", 0.6): 31.8, ("zone", 0.6): 39.2}
