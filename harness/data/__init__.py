"""Datasets: LeRobot-format write/read, normalisation statistics, the torch dataset, generation."""
