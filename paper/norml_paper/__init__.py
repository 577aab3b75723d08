"""norml_paper: the reproduction of "NoRML: No-Reward Meta Learning" (Yang et al., AAMAS 2019) on norml.

- `norml_paper.experiments`: the trainings behind each figure of the paper (and the families
  beyond it), `norml experiment NAME`;
- `norml_paper.figures`: the paper's report headings and solve thresholds, `norml paper-figures`;
- `norml_paper.claims`: the paper's claims checked on the committed results, `norml claims`;
- `norml_paper.cli`: those commands, which reach `norml` through the `norml.commands` entry points.

The library (`norml`) never imports this package. The committed results it reads are in the
repository's `results/`.
"""
