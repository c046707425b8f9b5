# The reference study's task: next-step rigid-body states from the logged signals (the default).
