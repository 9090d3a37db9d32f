# RL Baselines3 Zoo hyperparameters for the ambigrasp ids (SAC; SAC + HER on Lift-v0).
#   python -m rl_zoo3.train --algo sac --gym-packages ambigrasp --env ambigrasp/Grasp-v0 \
#     --conf-file "$(python -c 'import ambigrasp.assets as a, pathlib; print(pathlib.Path(a.__file__).parent / "zoo" / "sac.yml")')"
# These entries are also the defaults of `ambigrasp train-policy` (ambigrasp.policies.zoo).
# policy_kwargs / replay_buffer_kwargs are evaluated by the zoo.
ambigrasp/Grasp-v0:
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 2e4
  buffer_size: 100000
  learning_starts: 200
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: "dict(features_extractor_class=__import__('ambigrasp.policies.extractor', fromlist=['HypothesisSetExtractor']).HypothesisSetExtractor, features_extractor_kwargs=dict(features_dim=128))"

# Lift-v0: SAC + HER from scratch. The hover start alone learns nothing in 139k steps (the
# replayed episodes that move the object fall from 11.6% to 0.6%: HER's relabelled goals are
# where the object lay still), so the TRAINING env starts half of its episodes with the object
# already held and draws its goal heights in 0-18 cm (env_kwargs: the zoo passes them to the
# training env only; its evaluation env, like train-policy's, is the registered task), and the
# observations are normalised (as the Fetch HER baselines do). One gradient step per 2 env
# steps halves the wall time. The networks read the hand state, the perceived object offset,
# its robust pose and class beside the goals (RobustPoseExtractor), not the mode slots, their
# weights, the ambiguity and detection entries: constant under the oracle, varying under
# estimated perception and scaled to unit variance by VecNormalize, they held multi back (4%
# at 120k steps against 52-74% with the extractor). Measured: README, "SAC + HER on Lift-v0".
ambigrasp/Lift-v0:
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 3e5
  buffer_size: 400000
  learning_starts: 1000
  batch_size: 256
  learning_rate: !!float 1e-3
  gamma: 0.95
  tau: 0.05
  train_freq: 2
  gradient_steps: 1
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(features_extractor_class=__import__('ambigrasp.policies.extractor', fromlist=['RobustPoseExtractor']).RobustPoseExtractor, net_arch=[256, 256, 256])"
  normalize: "dict(norm_obs=True, norm_reward=False, clip_obs=5.0)"
  env_kwargs:
    in_hand_start_prob: 0.5
    goal_height_m: [0.0, 0.18]
