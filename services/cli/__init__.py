"""The ``legbots`` command line (typer lives only here)."""
