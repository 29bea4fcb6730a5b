# Beyond the thesis: why DBRM fails on-policy on Acrobot-v1 and MountainCar-v0 (issue 6's factor study).
# The residual weight beta of Baird's residual algorithm: 1 is DBRM (the gradient flows through
# max_a' Q(s', a')), 0 the semi-gradient of Q-learning with no target network, 0.25 to 0.75 in between.
# Everything else is the on-policy experiment's (onpolicy.yml), whose DBRM runs are the beta = 1 arm.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/factors_residual_weight.yml --out results
name: factors_residual_weight
mode: online
n_timesteps: 60000
n_evals: 11
eval_episodes: 100
eval_epsilon: 0.02
eval_max_episode_steps: 1000
grid:
  algo: [dbrm]
  env: [Acrobot-v1, MountainCar-v0]
  noise_level: [0.0]
  residual_weight: [0.0, 0.25, 0.5, 0.75]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  dbrm: {}
