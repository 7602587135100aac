"""Model, training, evaluation and export of the verifier CNN (installed as ``nestedtag.training``)."""
