# kitchen-state: `kitchen` with privileged observations. SAT and the policy read the joints and the
# simulator's object state (21 joint positions of the doors, knobs, switch and kettle) instead of
# the camera: no real robot has that channel, but training costs a third and the policy needs no
# image network, so it is the fast profile for research on everything else.
extends: kitchen
sat:
  obs: state
  # kitchen's memories of past joints and executed skills were measured on the camera, where two
  # sub-tasks cannot be seen done; the object state shows every one, and the state recipe stays as
  # its reports measured it.
  memory: []
  skill_memory: []
policy:
  obs: state
  # Policy lab, six validation orders, two draws, given the true sub-task: 0.886 / 0.873 at 150
  # epochs (~28 500 steps), 0.870 / 0.857 at 200, 0.821 / 0.783 at 100; the hinge door stalled
  # mid-swing less (docs/lab/policy-lab.md).
  epochs: 150
  batch: 256
  # closed-loop checks at a third, two thirds and the end of the ~28 350 steps
  eval_every: 9500
