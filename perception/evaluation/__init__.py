"""Offline evaluation: the paper's Table I in teleport mode and the episode
records shared with the flown evaluation."""
