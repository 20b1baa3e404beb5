site_name: Herding testbed
site_description: Humans and AI agents corralling targets together, after Patil et al. (2021)
docs_dir: docs
exclude_docs: |
  hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
    - search.highlight
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            docstring_style: null
            members_order: source
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
validation:
  omitted_files: warn
  not_found: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Getting started: index.md
  - Glossary: glossary.md
  - The task and the herder models: task.md
  - Guides:
      - Co-play in the browser: coplay.md
      - Running a study: study.md
      - Commands: commands.md
      - Using the world from Python: python.md
  - Results:
      - The paper's claims, tested: claims.md
      - Results: results.md
      - Agents against humans: humans.md
      - A human-like agent: human-like.md
      - "The paper's recipe from scratch: the audit": benchmarks/results/scratch_audit.md
  - Operations:
      - Reliability and security: operations.md
      - Scale-out: scale-out.md
  - The house:
      - Layout and architecture: architecture.md
      - Development: development.md
  - Reference:
      - Command line: cli.md
      - Python API: api.md
