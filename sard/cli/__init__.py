"""The `sard` command line: one module per subcommand, registered in `sard.cli.main`."""
