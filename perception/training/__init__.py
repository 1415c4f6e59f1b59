"""Making the models: detection datasets, confidence manifolds, the trainers of
the detector, its refiner and the navigation networks, and ``vantage train``."""
