# The uav-env book. Build and check every internal link and anchor (offline):
#   python -m venv /tmp/docs-venv && /tmp/docs-venv/bin/pip install -r docs/requirements.txt
#   /tmp/docs-venv/bin/mkdocs build --strict
# docs/api.md is generated from the proto: python scripts/proto_docs.py (grpcio-tools).
site_name: uav-env
site_description: >-
  A gRPC service hosting many multi-UAV collision-avoidance arenas for reinforcement
  learning, and the Python and Rust clients that train and fly policies against it.
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Scenarios: scenarios.md
  - Running servers: servers.md
  - Fleets and deployment: deploy.md
  - API reference: api.md
  - Python client: python-client.md
  - Training and evaluation: training.md
  - Results: results.md
  - Safety and mapping: safety-mapping.md
  - Exporting to Rust: export.md
  - The paper, term by term: paper.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md

# The hook puts the repository's BENCHMARKS.md and ARCHITECTURE.md into their pages; it is
# build code, not a page.
hooks:
  - docs/hooks/repo_files.py
exclude_docs: |
  hooks/
  requirements.txt
# An evaluation table that results.md links to.
not_in_nav: |
  results/eval.md

# Every internal link and anchor must resolve: with `strict`, each of these warnings fails
# the build.
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - toc:
      permalink: true
      toc_depth: 3
  - attr_list
  - admonition
  - tables
  - md_in_html
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
