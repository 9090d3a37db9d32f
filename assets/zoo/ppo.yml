# RL Baselines3 Zoo hyperparameters for the ambigrasp ids (PPO).
#   python -m rl_zoo3.train --algo ppo --gym-packages ambigrasp --env ambigrasp/Grasp-v0 \
#     --conf-file "$(python -c 'import ambigrasp.assets as a, pathlib; print(pathlib.Path(a.__file__).parent / "zoo" / "ppo.yml")')" \
#     --env-kwargs perception:"'multi'" action_frame:"'object'"
# These entries are also the defaults of `ambigrasp train-policy` (ambigrasp.policies.zoo).
# Grasp-v0 episodes are one step long (a contextual bandit): gamma and GAE barely matter, and
# one env x 256 steps gives each update the same data as 4 envs x 64 without three more
# renderers and estimators in the process (the ablation's PPO arms train with one env).
# policy_kwargs is evaluated by the zoo; __import__ makes the DeepSets extractor available
# without changing the zoo's namespace.
ambigrasp/Grasp-v0:
  policy: 'MultiInputPolicy'
  n_timesteps: !!float 2e4
  n_envs: 1
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(features_extractor_class=__import__('ambigrasp.policies.extractor', fromlist=['HypothesisSetExtractor']).HypothesisSetExtractor, features_extractor_kwargs=dict(features_dim=128))"
