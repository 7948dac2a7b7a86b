"""`antnav bench` (work in progress: see the issue tracker)."""

import click


@click.command("bench")
def command() -> None:
    """Not implemented yet."""
    raise click.ClickException("'antnav bench' is not implemented yet")
