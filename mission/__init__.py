"""Scripted missions: schema, validation, runner."""
