"""``crn-hil scenario``: print a resolved scenario (every default filled in)."""

from __future__ import annotations

import click

from crn_hil.cli.options import frames_option, resolve_scenario, scenario_option


@click.command()
@scenario_option
@frames_option
def scenario(scenario_spec: str | None, frames: int | None) -> None:
    """Validate a scenario and print it resolved, as TOML (copy it to make your own)."""
    from crn_hil.scenario_files import scenario_to_toml

    click.echo(scenario_to_toml(resolve_scenario(scenario_spec, frames)), nl=False)
