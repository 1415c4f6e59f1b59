"""The onboard companion computer: MAVLink client and vehicle mirror, video
input, geometry, the active-perception loop, search and orbit. Runs without the
simulator installed (no flightsim import)."""
