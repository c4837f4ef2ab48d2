# kitchen: a real run on a CPU. Skill discovery from video (both embodiments), SAT and a
# z-conditioned policy that see what a robot sees (the camera and the 9 joint positions, no simulator
# object state), smaller networks and fewer iterations than the paper so every stage fits the
# machine; everything else as the paper. kitchen-state is the same with the simulator's object
# state in place of the camera: privileged, faster, for research.
seed: 0
engine:
  workers: 2
sim:
  render_size: 128
  # The scripted operator needs a median 330 steps for four sub-tasks, 458 for the slowest 5 %
  # (the paper's human operators did them in 280): demonstrations and rollouts get 480 steps.
  # See README, "Deviations".
  max_steps: 480
collect:
  train_episodes: 150
  # Each training order the one of 32 uniform draws whose (done, next) transitions the orders so far
  # perform least: every transition 10-12 times in 150 orders (uniform: 3-21). Policy lab on the
  # first two validation orders, given the true sub-task, two draws: 0.968 / 0.978 against 0.948 / 0.905
  # uniform, as good as 300 uniform demonstrations (docs/lab/policy-lab.md).
  order_sampler: even_transitions
  # Five prompt demonstrations per validation and per test order, each rolled out 10 times
  # (eval.rollouts): with one, a seed's score on an order was SAT's reading of one video (on the
  # db67213 run at seed 0, the paper's order scored 50.0 in all 50 rollouts of its robot prompt),
  # so the seeds differed by 11 points where their tracked z differed by 1. kitchen-paper has 5 too.
  prompt_episodes: 5
  # Test orders (evaluate, `xskill report`) and validation orders (the labs, the in-training
  # closed-loop checks): never trained on. The paper's order is the first test order; the others were
  # drawn once, keeping the orders the scripted operator completed on 3 of 3 seeds:
  #   python bench/draw_orders.py --profile kitchen --seed 28 --test 3 --validation 6 --every-first
  # Six validation orders, the first two as before: with those two alone (both start with the
  # kettle) the task-conditioned policy sat at 0.94-0.98 in the policy lab, too near the ceiling to
  # rank its settings (docs/lab/policy-lab.md). Then three more, so that every sub-task the operator
  # can begin with begins one (the bottom burner fails alone from the start pose on seed 0): on the
  # six, four beginning with the kettle, the sphere prompt scored as the robot prompt through SAT,
  # so no lever of the cross-embodiment gap could be ranked there (docs/lab/sat-lab.md).
  held_out_orders:
    - [microwave, kettle, light_switch, slide_cabinet]
    - [microwave, light_switch, hinge_cabinet, bottom_burner]
    - [light_switch, kettle, microwave, top_burner]
  validation_orders:
    - [kettle, bottom_burner, light_switch, slide_cabinet]
    - [kettle, microwave, top_burner, bottom_burner]
    - [hinge_cabinet, light_switch, top_burner, bottom_burner]
    - [slide_cabinet, top_burner, hinge_cabinet, light_switch]
    - [kettle, light_switch, bottom_burner, hinge_cabinet]
    - [kettle, bottom_burner, light_switch, microwave]
    - [top_burner, light_switch, kettle, slide_cabinet]
    - [light_switch, bottom_burner, slide_cabinet, top_burner]
    - [microwave, hinge_cabinet, slide_cabinet, light_switch]
augment:
  # 64 px frames: a third of the encoder's cost at 112 px, and doors, kettle and sphere stay visible.
  size: 72
  crop: 64
skill:
  # The authors' time scale: a clip spans ~2 s (their 9 sampled frames of 100 per episode), long
  # enough for a door to open or the kettle to move the same way in both embodiments; the TCN
  # windows count frames on that scale too (see README, "Deviations").
  clip_len: 24
  tcn_pos_window: 12
  tcn_neg_window: 36
  frames_per_video: 50
  # The clip's first and last frame and their difference (docs/lab/skill-lab.md): in the
  # difference the doors opened minutes ago cancel and what moves now remains. With the frames
  # alone the space encoded how far an episode had got, not the sub-task (retrieval on other
  # episodes 0.19, untrained 0.18); with the difference 0.55 after 380 steps.
  clip_input: frames+motion
  width: 128
  layers: 2
  ff: 512
  prototypes: 128
  batch_videos: 8
  # 3e-4: at 1e-3 a fresh encoder can settle in the collapsed state (both losses at chance).
  lr: 3.0e-4
  freeze_prototypes_iters: 1
  # ~38 steps per iteration (300 videos / 8), ~1.1 s a step with 2 threads on this CPU. At 30
  # iterations (b843a96) the alignment check on training episodes had levelled off by step 400:
  # other-episode retrieval 0.587 at 400, 0.55-0.57 from 500 to 1140; NMI 0.399 at 400, 0.416 at
  # the end (docs/lab/performance.md). 12 iterations stop at step 456, 60 % less time.
  iterations: 12
  eval_every: 100
  embed_batch: 256
sat:
  tokens: 100
  # The demo's skill tokens encoded once per demo, the state reading them by cross-attention, and
  # batches of 16 demo chunks of 16 states: ~10x less work a step than the paper's layout
  # (`layout: joint`, which reruns the transformer over the tokens for every state); see
  # docs/lab/performance.md.
  layout: cross
  demos_per_batch: 16
  layers: 2
  # An epoch is every robot frame (~50k, ~171 steps of 256 after the held-out split). At 3 epochs
  # the loss was still falling fast (0.36 -> 0.10 over the last 400 steps; held-out MSE 0.131 vs
  # 0.378 for the mean) and SAT's z scored 64.5 / 26.5 / 4.0 where the tracked z scored 81.5
  # (docs/lab/kitchen-runs.md). On the 6eff26b camera run's z, nine validation orders, the mean of
  # same / cross x1 / cross x1.5: 45.4-51.7 at 10 epochs (three draws of SAT's training) against
  # 36.0 at 5 and 44.4 at 20 (docs/lab/sat-lab.md).
  epochs: 10
  batch: 256
  # Half the demos read, each epoch, their list retold from the human training videos (RHyME's
  # imagined lists, xskill/data/imagined_lists.py). SAT lab on the b843a96 z, validation orders,
  # 20 rollouts: same / cross x1 / cross x1.5 = 51.2 / 49.4 / 52.5 against 48.8 / 43.8 / 43.8 with
  # robot lists only; all retold lists (share 1.0) 36.9 / 40.0 / 39.4 (docs/lab/sat-lab.md).
  imagined_share: 0.5
  # Each retold list drawn from the human videos at 1x or at 1.5x (their z embedded from every 1.5th
  # frame, as a 1.5x prompt's are). SAT lab on the eef5ced z, nine validation orders, 20 rollouts:
  # same / cross x1 / cross x1.5 = 64.0 / 63.9 / 60.3 against 62.1 / 54.3 / 49.0 at 1x alone
  # (docs/lab/sat-lab.md). Retiming the z lists instead (`list_speeds`) lost.
  imagined_speeds: [1.0, 1.5]
  # On the e7cb3c7 run's z (validation orders, 20 rollouts): at lr 1e-4 the loss was still falling
  # at the last step (0.060) and the sphere prompt scored 33.8 / 31.2; at 1e-3 (loss 0.034) 50.0 /
  # 46.9, the robot prompt 46.9 against 45.6 (docs/lab/sat-lab.md).
  lr: 1.0e-3
  # More noise on the joints alone (rad): in closed loop the arm stands where no demonstration had
  # it, and SAT, reading the arm over the objects, skipped the kettle on the test orders before it
  # had moved. SAT lab, nine validation orders, the mean of same / cross x1 / cross x1.5: seed 0
  # 71.1 at 0.6 against 68.2 at 0.3, 70.1 at 1.0 and 62.3 without; seed 1 76.1 against 68.1, 70.5
  # and 62.0 (docs/lab/sat-lab.md). On the camera run's SAT: 52.3 at 0.6 against 41.7 without and
  # 41.2 at 3.0 (the camera alone); one observation 16 steps back (`history`) gave 54.2, the sphere
  # prompt unchanged, and 48 back 51.0 against 51.7 on the 6eff26b run: it stays off.
  joint_noise: 0.6
  # The joints 16, 32, 64, 128 and 256 steps back beside the current observation: the camera does
  # not show the light switch or the bottom burner done, where the arm has been does. On the camera
  # run at 877104b, nine validation orders, the mean of same / cross x1 / cross x1.5 over three
  # draws of SAT's training: 50.8 / 54.0 / 50.2 against 45.7 / 50.7 / 47.4 without (every draw up,
  # cross x1 +5.6, cross x1.5 +4.6, same +0.8; docs/lab/sat-lab.md).
  memory: [16, 32, 64, 128, 256]
  # What the robot itself did: the z of its own latest clip that had ended 0, 32, 64, 128 and 256
  # steps back (its camera through the skill encoder SAT carries). On the camera run at 70d0726,
  # nine validation orders, same / cross x1 / cross x1.5, two paired draws of SAT's training:
  # 72.8 / 66.1 / 62.2 and 76.4 / 60.0 / 58.9 against 66.1 / 57.8 / 56.4 and 63.9 / 51.7 / 51.4
  # with the joints' memory alone; the robot prompt through SAT now above the joints' tracker
  # (70.3; docs/lab/sat-lab.md).
  skill_memory: [0, 32, 64, 128, 256]
  # The camera as the policy reads it (the augment stage's 64 px frames, centre-cropped) and the
  # joints, through an image network of its own (not shared with the policy): the skill encoder's
  # three-layer CNN, trained from scratch, each training image shifted by up to 4 px. The same CNN
  # with skill-embed's weights, frozen (`image_encoder: skill`), lost on the nine validation orders:
  # same / cross x1 / cross x1.5 32.8 / 22.5 / 20.0 against 53.6 / 54.4 / 48.9 (docs/lab/sat-lab.md).
  obs: image+proprio
  image_encoder: conv3
  image_shift: 4
policy:
  # Camera + joints, no object state: a three-layer CNN (~3 MMAC a 64 px frame; ResNet18 at 112 px
  # costs ~0.45 GMAC) with random shifts of up to 4 px. Policy lab, nine validation orders, given
  # the true sub-task, the seed-0 draw: 0.950 pooled (0.889 full sequences) after 50 epochs, against
  # 0.951 (0.852) for the state policy after 150 (docs/lab/policy-lab.md, "The camera").
  obs: image+proprio
  image_encoder: conv3
  image_shift: 4
  # The policy lab's recipe (docs/lab/policy-lab.md): an MLP denoiser (4 x 512, below) predicting the
  # clean chunk of absolute joint targets at lr 1e-3, ~19k steps of 256 (150 epochs in
  # kitchen-state, 50 here),
  # executed in chunks of 8. Given the true sub-task it scored 0.84-0.87 on the held-out order in
  # the lab (50 rollouts, two evaluation seeds; 0.72-0.80 full sequences). Offsets from the
  # observed joints scored 0.44 in chunks and 0.60 ensembled (they carry the observation noise
  # into every target of a chunk); the earlier U-Net 32/64/128 scored 0.10.
  network: mlp
  mlp_width: 512
  # Policy lab, six validation orders, two draws, 150 epochs: 4 x 512 0.935 / 0.905 against 3 x 512
  # 0.886 / 0.873; the hinge door as the next sub-task passed 70 / 63 % against 58 / 51 %
  # (docs/lab/policy-lab.md).
  mlp_depth: 4
  prediction: sample
  relative_actions: false
  lr: 1.0e-3
  warmup_steps: 500
  # 50 epochs in batches of 128 (~18 900 steps; the state policy needs 150 epochs of 256,
  # kitchen-state). Twice the steps of batch 256 at the same cost a sample (0.195 s a step at one
  # thread against ~0.36): SAT lab, the camera run's SAT, nine validation orders, same / cross x1 /
  # cross x1.5 / tracked 60.3 / 51.4 / 51.4 / 68.1 against 53.6 / 54.4 / 48.9 / 55.6 at 256, and
  # with the tracker on the simulator state (diagnostic) 75.6 against 68.9 (docs/lab/sat-lab.md).
  epochs: 50
  batch: 128
  execution: chunks
  action_horizon: 8
  # Each training window reads the z of a step up to 16 steps (1.3 s) from its own: a prompt's z,
  # tracked or read by SAT, is never in step with the rollout (1 s apart, two z of one demo have cosine
  # 0.72). SAT lab, validation orders, 20 rollouts, same / cross x1 / cross x1.5 / tracked: on the
  # 30b5857 seed-0 z 66.9 / 65.6 / 67.5 / 76.9 at 16, 66.2 / 63.1 / 65.6 / 82.5 at 8, 54.4 / 55.6 /
  # 46.2 / 57.5 without; on the seed-1 z 50.6 / 57.5 / 55.0 / 83.8 at 16, 53.8 / 48.8 / 47.5 / 75.0
  # at 8. Mean of the four over both draws: 65.5 at 16, 62.8 at 8 (docs/lab/sat-lab.md).
  z_jitter: 16
  # N(0, 0.5) on every entry of the z each training window reads (z's spread is ~0.64 an entry, SAT's
  # held-out error ~0.24): the policy learns to read z only as finely as SAT gives it. SAT lab on the
  # a74bc34 seed-0 z and SAT, validation orders, 20 rollouts, same / cross x1 / cross x1.5 / tracked:
  # 61.3 / 61.9 / 60.6 / 75.8 at 0.5 against 53.5 / 55.8 / 54.6 / 83.5 without, 58.5 / 58.3 / 56.9 /
  # 75.4 at 0.25, 54.8 / 55.0 / 50.6 / 64.8 at 1.0 (docs/lab/sat-lab.md); chosen on the seed-0 draw,
  # the test-order report has both seeds (docs/results/kitchen). On the camera run's z and SAT, 0.25
  # gave 45.6 / 42.8 / 41.9 / 56.7 against 53.6 / 54.4 / 48.9 / 55.6 at 0.5 (nine orders, 2 rollouts).
  z_noise: 0.5
  # Closed-loop checks (4 rollouts) at a third, two thirds and the end of the ~18 900 steps: every
  # 2000 steps of the state policy's 28 350 (14 checks) they were most of the ~100 s a 1252 s
  # policy-train spent outside its training steps (an estimate: the saves and the loading are in that
  # too). They run the EMA copy with their own generators, so the trained weights do not depend on
  # how often they run.
  eval_every: 6300
  eval_rollouts: 4
eval:
  max_steps: 480
  # per prompt: 50 per order over its 5 prompts
  rollouts: 10
  # The sphere videos are paired re-renders, so the sphere-tracked diagnostic can run. 4 rollouts
  # per prompt (20 per order): it only has to tell its score from tracked's, and its rollouts fail
  # to the step limit (at 50 per order it was a fifth of evaluate).
  tracked_cross_rollouts: 4
  # The camera policy's tracker on the simulator state (diagnostic): 4 rollouts per prompt, 20 per
  # order, enough to tell it from tracked on the joints (13 points apart on the validation orders,
  # docs/lab/sat-lab.md). It does not run on kitchen-state, whose tracker reads the objects already.
  tracked_state_rollouts: 4
