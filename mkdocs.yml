site_name: placecell
site_description: >-
  LiDAR place recognition as classification over 1 m grid cells, with a
  nuScenes-format LiDAR world simulator.
docs_dir: docs

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

# docs/results/<study>-<world>/ holds the tables a study writes (`--publish DIR`); the study
# pages include them with pymdownx.snippets, so they are not pages of their own.
exclude_docs: |
  /results/**/*.md

nav:
  - Overview: index.md
  - Install: install.md
  - The method in one scan: method.md
  - Data: data.md
  - The simulator: simulator.md
  - Protocols and metrics: protocols.md
  - Model and training: training.md
  - Scaling the classifier: sampled-head.md
  - "Deploy: export and serve": deploy.md
  - Studies:
      - How studies work: studies/index.md
      - Baselines side by side: studies/compare.md
      - Learning from fewer samples: studies/learn.md
      - Hold one map out: studies/holdout.md
      - Cell size and neighbour mask: studies/cells.md
      - Unmatched queries: studies/unmatched.md
      - Appendix sweep and quality run: studies/sweep-quality.md
  - Speed: speed.md
  - Choices we made: choices.md
  - Package layout: layout.md

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs]
      check_paths: true
