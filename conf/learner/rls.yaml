# Constant-trace recursive least squares: an online linear ARX on the current sample.
_target_: flexid.online.recursive.ConstantTraceRLS
_partial_: true
trace: null        # null: one per regressor (P starts at I)
forgetting: 1.0
