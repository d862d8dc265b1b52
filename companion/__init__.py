"""The companion product: fixed-rate loop, mission, CLI, config, logs, plots, systemd."""
