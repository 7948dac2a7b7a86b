"""`antnav replay` (work in progress: see the issue tracker)."""

import click


@click.command("replay")
def command() -> None:
    """Not implemented yet."""
    raise click.ClickException("'antnav replay' is not implemented yet")
