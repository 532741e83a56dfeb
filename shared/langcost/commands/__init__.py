"""``langcost``'s subcommands, one module per group; ``langcost.cli`` puts them on one parser."""
