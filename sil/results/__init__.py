"""What a run leaves: the per-tick recording, streamed statistics, metrics and the run
directory (docs/design.md section 9)."""
