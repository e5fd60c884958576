"""Online residual learning: networks, replay and eligibility rules, learner (R18-R27)."""
