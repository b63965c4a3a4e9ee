# The user guide: docs/*.md, plain Markdown that reads on a git forge as it is.
# Build: .venv/bin/mkdocs build --strict (tests/test_docs.py does, so a broken link fails).
site_name: usv-cosim
site_description: An underactuated USV and its MPC tracking controller as FMI 2.0 and 3.0 units, with an fmpy co-simulation orchestrator
docs_dir: docs
site_dir: build/site
theme:
  name: readthedocs
extra_css:
  - css/guide.css
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
nav:
  - Introduction: index.md
  - Getting started: getting_started.md
  - The paper's cases: paper_cases.md
  - Scenarios: scenarios.md
  - The FMUs in other tools: other_tools.md
  - Swapping the plant: plant_swap.md
  - Identifying the plant: identify.md
  - Hardware in the loop: hil.md
  - "The target runner: DCP": target.md
  - Sweeps on Dask: sweeps.md
  - SSP: ssp.md
  - Engines: engines.md
  - Native FMUs: native_fmus.md
  - "The hi-fi vessel: CyberShip II": hifi_vessel.md
  - Beyond the paper: beyond_the_paper.md
  - The mission library: missions.md
  - Performance: performance.md
  - Design:
      - The layout and one step: design.md
      - The interface contract: interface.md
      - The controller library: controller.md
      - Serialized FMU state: fmu_state.md
  - Development: development.md
