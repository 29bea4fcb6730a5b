# Beyond the thesis: time-limit truncations stored as terminal transitions, as 2019 Gym's done=True
# at the time limit made every library of the thesis's time do (handle_timeout_termination=False).
# Everything else is the on-policy experiment's (onpolicy.yml), whose runs bootstrap at the time limit.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/factors_timeouts.yml --out results
name: factors_timeouts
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
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  dbrm:
    replay_buffer_kwargs: {handle_timeout_termination: false}
