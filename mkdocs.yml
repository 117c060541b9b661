site_name: tubedagger
site_description: TubeDAgger, an independent implementation in JAX/Brax, with its baselines
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
nav:
  - Home: index.md
  - The demo: demo.md
  - "Results: who wins where": results.md
  - Guides:
      - The command line: cli.md
      - Command-line reference: cli-reference.md
      - Environments: envs.md
      - "Experts: bring your own": experts.md
      - Reach-tubes: tubes.md
      - "No tuning per env: construction auto": auto-tube.md
      - The interactive loop: loop.md
      - Experiments and sweeps: experiments.md
      - The dataset out: dataset.md
      - Gymnasium envs: gymnasium.md
      - The host driver: host.md
      - A person as the expert: teleop.md
      - Time alignment: alignment.md
      - Tests, benchmarks, dependencies: development.md
  - API reference:
      - envs: api/envs.md
      - experts: api/experts.md
      - tube: api/tube.md
      - loop: api/loop.md
      - experiments: api/experiments.md
      - host: api/host.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            members_order: source
            show_source: false
            show_root_heading: true
            heading_level: 2
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:
  nav:
    omitted_files: info
  links:
    not_found: warn
    unrecognized_links: info
