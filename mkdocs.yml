# The documentation site: `mkdocs build --strict` (in .ci/run) or `mkdocs serve`, with the docs extra
# installed (pip install -c constraints.txt -e ".[docs]"). The API reference is read from the docstrings
# by mkdocstrings, statically: building the site imports neither norml nor JAX.
site_name: norml
site_description: No-Reward Meta Learning (NoRML) and MAML-RL in JAX
docs_dir: docs
site_dir: site
exclude_docs: /hooks.py
hooks:
  - docs/hooks.py  # shapes such as [n][n] in docstrings are not cross-references

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - toc.follow
    - content.code.copy
    - search.highlight

# broken links, links to missing anchors and pages left out of the navigation fail the strict build
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - autorefs
  - mkdocstrings:
      handlers:
        python:
          paths: [., paper]  # norml, and the reproduction's norml_paper
          options:
            docstring_style: google
            filters: public
            members_order: source
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_submodules: false
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            show_if_no_docstring: true
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Environments: environments.md
  - Bring your own env: custom-envs.md
  - Deploy on a robot: deploy.md
  - Scaling out: scaling.md
  - The command line: cli.md
  - Speed: speed.md
  - API reference:
      - api/index.md
      - The envs: api/envs.md
      - Learner, networks, rollouts: api/learner.md
      - Configs and training: api/training.md
      - Evaluation and statistics: api/evaluation.md
      - Deployment: api/deploy.md
      - Figures: api/figures.md
      - Sweeps: api/sweep.md
      - The reproduction (norml_paper): api/reproduction.md
  - The paper's reproduction:
      - reproduction/index.md
      - The claims table: reproduction/claims.md
      - The point tasks: reproduction/point.md
      - Cartpole: reproduction/cartpole.md
      - The half cheetah: reproduction/half-cheetah.md
      - The MuJoCo families: reproduction/mujoco-families.md
      - When does reward-free adaptation help?: adaptation.md
  - Development: development.md
