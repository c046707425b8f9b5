# Gaussian RBF with fixed centres (n_centres evenly spaced training samples) and width; output
# weights by constant-trace RLS.
_target_: flexid.online.recursive.RecursiveRBF
_partial_: true
n_centres: 40
width: 2.5
