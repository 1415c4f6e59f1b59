"""The vehicle's camera: the streamer that renders and sends frames, and the
stream viewer (``vantage view``)."""
