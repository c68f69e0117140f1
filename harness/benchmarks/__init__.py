"""Every benchmark as data: one record each (`records`) and the LIBERO and RoboCasa-GR1 task
registries it reads. Standard library only: the benchmark clients import these modules inside
their own environments, where the harness's dependencies are absent."""
