# The hybrid MLP: the recursive MLP plus linear input-to-output connections.
defaults:
  - mlp
  - _self_
hybrid: true
