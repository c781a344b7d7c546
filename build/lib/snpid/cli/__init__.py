"""The bench: the typer CLI, the in-process harness, process launch, sweeps and the paper study."""
