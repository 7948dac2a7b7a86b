"""`antnav calibrate` (work in progress: see the issue tracker)."""

import click


@click.command("calibrate")
def command() -> None:
    """Not implemented yet."""
    raise click.ClickException("'antnav calibrate' is not implemented yet")
