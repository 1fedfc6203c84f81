"""Logger: MCAP record, replay and repair, and the Rerun dashboard (the only home of mcap and rerun)."""
