"""`antnav view` (work in progress: see the issue tracker)."""

import click


@click.command("view")
def command() -> None:
    """Not implemented yet."""
    raise click.ClickException("'antnav view' is not implemented yet")
