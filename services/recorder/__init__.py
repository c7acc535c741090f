"""The run's recording sink and its viewers (Rerun's own binary, started the project's way)."""
