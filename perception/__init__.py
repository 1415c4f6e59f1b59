"""Perception, by role: ``detectors`` and ``navigation`` (inference, what the
companion flies with), ``training`` (datasets, manifolds, trainers) and
``evaluation`` (Table I). Flight code imports the inference parts only."""

#: the navigation policies by name (:mod:`perception.navigation.policies`): the
#: rows of the paper's Table I, then ``approach``, our reference that is not in the paper
PAPER_POLICIES = ("static", "random", "classification", "proposed")
POLICIES = PAPER_POLICIES + ("approach",)
