"""The command line: thin click adapters over `turbid3d_cli.stages`."""
