"""Ground station: targets and commands to a swarm, live status, recording, plots, the demo."""
