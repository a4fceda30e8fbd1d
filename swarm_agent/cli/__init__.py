"""Command-line interface: thin typer layer over the core and the processes."""
