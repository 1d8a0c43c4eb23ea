"""Every ``swarmd bench`` subcommand and the harnesses only benchmarks use (nothing imports this package)."""
