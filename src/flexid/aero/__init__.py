"""Aerodynamic coefficients and stability derivatives (the study's title): equation-error
coefficients per sample from the sortie metadata's airframe, least squares with coloured-residual
standard errors, and derivatives of a trained coefficient network beside the simulator's truth.

Reads sorties and coefficient runs (``task=coefficients``); hands the data stage its derived
channels (:class:`~flexid.aero.coefficients.CoefficientDerivation`) and writes derivative tables.
"""
