site_name: fusionlib
site_description: Multimodal fusion layers for PyTorch behind one interface
repo_name: torch-fusionlib
docs_dir: docs
strict: true
# Pages as page.html, not page/index.html: the built site works opened from disk (file://), where a link
# to a folder shows a directory listing. The offline plugin does the same for the search.
use_directory_urls: false
# Tables that benchmarks/choosing.py, targets.py and compiled.py write, included into choosing.md and
# benchmarks.md as snippets, not pages of their own.
exclude_docs: |
  choosing/*.md
  benchmarks/targets*.md
  benchmarks/compiled*.md
  hooks/

theme:
  name: material
  # The system's fonts: Material's default loads Roboto from Google's servers.
  font: false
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
  - Tutorials:
      - Getting started: getting-started.md
      - The BEEF driving example: driving.md
      - The VQA example: vqa.md
  - How-to guides:
      - Adding a fusion: adding-a-fusion.md
      - Missing inputs: missing-inputs.md
      - Attention pooling: attention-pooling.md
      - Testing a fusion: testing.md
      - Measuring your fusions: measuring.md
      - Export and deployment: export.md
      - Migration from block.bootstrap / MMF / ConfigILM: migration.md
  - Reference:
      # Each fusion's page is added after the overview by docs/hooks/fusion_pages.py, from the registry.
      - The fusions:
          - Overview: fusions/index.md
      - Token fusion:
          - Overview: tokens/index.md
          - BilinearAttention: tokens/bilinear-attention.md
          - BAN: tokens/ban.md
          - CrossAttention and MulT: tokens/cross-attention.md
          - CoAttention and SelfAttentionPool: tokens/co-attention.md
      - API:
          - fusionlib: api/fusionlib.md
          - fusionlib.tokens: api/tokens.md
          - fusionlib.functional: api/functional.md
          - fusionlib.testing: api/testing.md
          - fusionlib.interop: api/interop.md
          - fusionlib.bench: api/bench.md
      - Changelog: changelog.md
  - Explanation:
      - Choosing a fusion: choosing.md
      - Design: design.md
  - The benchmark record:
      - Targets and measurements: benchmarks.md
      - Scaling studies: benchmarks/scaling.md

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
  - pymdownx.highlight:
      pygments_lang_class: true  # language-pycon on the doctests' blocks (docs/hooks/doctest_blocks.py)
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [docs, .]
      check_paths: true

# The formulas become MathML when the site is built (docs/hooks/render_math.py): no script, no network.
hooks:
  - docs/hooks/render_math.py
  - docs/hooks/fusion_pages.py
  - docs/hooks/doctest_blocks.py
# The offline plugin's web-worker shim (for the search from file://), shipped with the site: the plugin
# would load it from unpkg.com. iframe-worker 1.0.4, MIT (docs/javascripts/iframe-worker-LICENSE.txt).
extra:
  polyfills:
    - javascripts/iframe-worker-shim.js
extra_css:
  - stylesheets/math.css
  - stylesheets/tables.css
  - stylesheets/code.css

plugins:
  - search
  # The search index shipped with the pages, so that the search runs from file:// with no server.
  - offline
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
