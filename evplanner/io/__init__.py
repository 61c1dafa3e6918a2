"""Files and viewers: MCAP recording and replay, the Rerun mirror, generated schemas, safe writes."""
