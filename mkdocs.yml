site_name: fusionlib
site_description: Multimodal fusion layers for PyTorch behind one interface
repo_name: torch-fusionlib
docs_dir: docs
strict: true
# Tables that benchmarks/choosing.py, targets.py and compiled.py write, included into choosing.md and
# benchmarks.md as snippets, not pages of their own.
exclude_docs: |
  choosing/*.md
  benchmarks/targets*.md
  benchmarks/compiled*.md
  hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      toggle:
        icon: material/weather-night
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/weather-sunny
        name: Light mode

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Choosing a fusion: choosing.md
  # Each fusion's page is added after the overview by docs/hooks/fusion_pages.py, from the registry.
  - The fusions:
      - Overview: fusions/index.md
  - Missing inputs: missing-inputs.md
  - Attention pooling: attention-pooling.md
  - Token fusion:
      - Overview: tokens/index.md
      - BilinearAttention: tokens/bilinear-attention.md
      - BAN: tokens/ban.md
      - CrossAttention and MulT: tokens/cross-attention.md
      - CoAttention and SelfAttentionPool: tokens/co-attention.md
  - Adding a fusion: adding-a-fusion.md
  - Testing kit: testing.md
  - Export and deployment: export.md
  - Migration from block.bootstrap / MMF / ConfigILM: migration.md
  - The BEEF driving example: driving.md
  - The VQA example: vqa.md
  - Benchmarks:
      - Benchmarks: benchmarks.md
      - Scaling studies: benchmarks/scaling.md
  - API reference:
      - fusionlib: api/fusionlib.md
      - fusionlib.tokens: api/tokens.md
      - fusionlib.functional: api/functional.md
      - fusionlib.testing: api/testing.md
      - fusionlib.interop: api/interop.md
      - fusionlib.bench: api/bench.md

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs, .]
      check_paths: true

# The formulas become MathML when the site is built (docs/hooks/render_math.py): no script, no network.
hooks:
  - docs/hooks/render_math.py
  - docs/hooks/fusion_pages.py
extra_css:
  - stylesheets/math.css
  - stylesheets/tables.css

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]
            heading_level: 2
