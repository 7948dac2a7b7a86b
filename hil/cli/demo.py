"""`antnav demo` (work in progress: see the issue tracker)."""

import click


@click.command("demo")
def command() -> None:
    """Not implemented yet."""
    raise click.ClickException("'antnav demo' is not implemented yet")
