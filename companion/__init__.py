"""The onboard companion computer: MAVLink client, video, active perception."""
