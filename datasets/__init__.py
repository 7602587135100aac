"""Dataset pipeline (installed as ``nestedtag.datasets``): synthetic frames, real-footage
import, the on-disk format, and candidate patches for the verifier CNN."""
