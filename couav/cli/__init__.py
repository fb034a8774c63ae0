"""Command-line shell over the library: one thin module per subcommand."""
