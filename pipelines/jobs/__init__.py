"""The per-unit jobs that combine training, evaluation, acceptance and export (DESIGN §2)."""
