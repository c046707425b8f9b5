"""Online identification: the quadcopter study's recursive learners (RLS, MLP, HMLP, RBF, MRAN,
EMRAN), the UAV study's online + offline multi-network, and ``flexid-online``'s replay of the
held-out sorties one sample at a time, scored like the held-out evaluation.

Reads a campaign's sorties; hands on metrics and reports in the evaluation's format.
"""
