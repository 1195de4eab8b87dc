"""Command-line training programs."""
