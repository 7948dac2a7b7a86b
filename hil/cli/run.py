"""`antnav run` (work in progress: see the issue tracker)."""

import click


@click.command("run")
def command() -> None:
    """Not implemented yet."""
    raise click.ClickException("'antnav run' is not implemented yet")
