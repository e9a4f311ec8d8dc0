"""Options shared by subcommands."""
from __future__ import annotations

import click

quiet_option = click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
force_option = click.option("--force", is_flag=True, help="Overwrite existing output files.")
seed_option = click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
