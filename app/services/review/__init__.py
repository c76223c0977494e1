"""The researcher's side: dashboard, monitor, quality, review, payouts, deletions, exports."""
