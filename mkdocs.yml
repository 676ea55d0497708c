site_name: momentctl
site_description: Pattern control of robot swarms through their moments
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Readings of the paper: readings.md
  - Tasks and patterns: tasks.md
  - Optimal control: ocp.md
  - MPC and steering: mpc.md
  - Learners (PPO, APG): learners.md
  - Comparison and scenarios: comparison.md
  - Physics (sim3d): sim3d.md
  - ROS 2: ros2.md
  - CLI and run folders: cli.md
  - Results: results.md
  - Experiments: experiments.md
  - API reference: api.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 2
            filters: ["!^_"]

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
