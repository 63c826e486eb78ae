"""The `swarm` command line."""
import click


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def cli() -> None:
    """swarm-map: multi-robot exploration and map building (IAS-SS)."""


def main() -> None:
    cli(auto_envvar_prefix="SWARM")
