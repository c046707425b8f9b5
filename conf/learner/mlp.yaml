# One tanh hidden layer trained by the recursive prediction-error (Gauss-Newton) update,
# constant-trace covariance.
_target_: flexid.online.recursive.RecursiveMLP
_partial_: true
n_hidden: 10
hybrid: false
trace: null
forgetting: 1.0
