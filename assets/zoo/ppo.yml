# RL Baselines3 Zoo hyperparameters for the ambigrasp ids (PPO).
#   python -m rl_zoo3.train --algo ppo --gym-packages ambigrasp --env ambigrasp/Grasp-v0 \
#     --conf-file "$(python -c 'import ambigrasp.assets as a, pathlib; print(pathlib.Path(a.__file__).parent / "zoo" / "ppo.yml")')" \
#     --env-kwargs perception:"'multi'" action_frame:"'object'"
# Grasp-v0 episodes are one step long (a contextual bandit): gamma and GAE barely matter, and
# short rollouts keep updates frequent. policy_kwargs is evaluated by the zoo; __import__ makes
# the DeepSets extractor available without changing the zoo's namespace.
ambigrasp/Grasp-v0:
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 2e4
  n_envs: 4
  n_steps: 64
  batch_size: 64
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(features_extractor_class=__import__('ambigrasp.policies.extractor', fromlist=['HypothesisSetExtractor']).HypothesisSetExtractor, features_extractor_kwargs=dict(features_dim=128))"
