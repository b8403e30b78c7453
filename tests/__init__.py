"""The specification: see the README, "Tests"."""
