# Lightning DDP: several GPUs, several nodes, or (for tests) several CPU processes with gloo.
# GPUs:  flexid-train trainer=ddp trainer.accelerator=gpu trainer.devices=4 [trainer.num_nodes=2]
defaults:
  - default
  - _self_
strategy: ddp
accelerator: cpu
devices: 2
num_nodes: 1
sync_batchnorm: false
