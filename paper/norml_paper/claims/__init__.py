"""The paper's section-6 claims, each checked on the committed experiment results.

`claims_table(results)` reads `results/<experiment>/` (the run directories of `norml experiment
NAME --out results/NAME`, and the figure data its `figures/` folder holds) and returns one
`Verdict` per claim: what the paper reports, what norml measured (IQM, 95 % stratified-bootstrap
CI, seeds, setting) and whether the claim holds. `norml claims results/ --readme
docs/reproduction/claims.md` writes the table between that page's claims markers.

Decision rules (fixed before looking at the results):
- "X ends above Y": the 95 % CI of P(X > Y) over seeds' final held-out returns lies above 0.5;
  below 0.5 means the reverse holds; otherwise inconclusive.
- "X converges faster than Y": the same on each seed's first evaluation that reaches the solve
  threshold (a seed that never reaches it counts as after the last evaluation).
- "solves" / "cannot solve": the fraction of seeds whose final held-out return reaches the env's
  solve threshold (norml_paper.figures.SOLVE_THRESHOLDS).
- The cheetah's pitch (Fig. 6b, one seed): DR's pitch standard deviation above fine-tuned NoRML's,
  and DR's mean return within 10 % of NoRML's (the paper's "similar return").
- Rollouts needed (Fig. 7): the fewest K whose post-adaptation return is within 90 % of the best K.
- Beyond the paper, the families that need adaptation (the adaptation figure's data,
  `norml.evaluation`, IQM over seeds with 95 % stratified-bootstrap CIs):
  - "needs adaptation": DR's mean held-out return above standing (the zero action) is below
    60 % of the oracles' (`norml.evaluation.needs_adaptation`);
  - "task-specific" and "the inner step adds to the offset": the CI of the specificity (mean
    diagonal - mean off-diagonal of the cross-task matrix), and of post - offset-only, lies above
    0; below 0 means the reverse; otherwise inconclusive; fewer than 2 seeds: inconclusive;
  - "closes half the gap": the IQM of (post - DR) / (oracle - DR) is at least 0.5; the claim
    fails when the CI's upper end is below 0.5, and is inconclusive in between.

Layout: norml_paper/claims/measure.py reads the results and measures (`Results`, `finals`,
`compare`, ...); norml_paper/claims/table.py holds the claims (`CLAIMS`), `claims_table` and the markdown table.
"""

from norml_paper.claims.measure import (
    BEGIN,
    END,
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    NOT_RUN,
    Results,
    Verdict,
    compare,
    describe,
    finals,
    finished,
    first_solved,
)
from norml_paper.claims.table import CLAIMS, Check, claims_table, markdown, write_readme_section

__all__ = [
    "BEGIN",
    "CLAIMS",
    "END",
    "FAILS",
    "HOLDS",
    "INCONCLUSIVE",
    "NOT_RUN",
    "Check",
    "Results",
    "Verdict",
    "claims_table",
    "compare",
    "describe",
    "finals",
    "finished",
    "first_solved",
    "markdown",
    "write_readme_section",
]
