"""`antnav mock` (work in progress: see the issue tracker)."""

import click


@click.command("mock")
def command() -> None:
    """Not implemented yet."""
    raise click.ClickException("'antnav mock' is not implemented yet")
