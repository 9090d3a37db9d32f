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

ambigrasp/Lift-v0:
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 2e5
  buffer_size: 1000000
  learning_starts: 1000
  batch_size: 256
  learning_rate: !!float 1e-3
  gamma: 0.95
  tau: 0.05
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[256, 256, 256])"
