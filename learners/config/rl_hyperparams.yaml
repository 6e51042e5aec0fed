# Hyperparameters of the RL baselines (`ratff train-rl`), in the style of rl-baselines3-zoo:
#   <algo>:
#     <env id> | default:      # an env id's entry wins over `default`
#       policy: MlpPolicy      # then the algorithm's keyword arguments
#       ...
# Differences from the zoo: one file for all algorithms (keyed by algorithm first), and `policy_kwargs`,
# `wrapper_kwargs` and `env_kwargs` are YAML mappings, not Python strings to evaluate. Special keys (not passed
# to the algorithm): `n_timesteps` (default trials when --trials is not given), `n_envs` (default --n-envs),
# `noise_type` + `noise_std` (action noise of TD3/DDPG: normal or ornstein-uhlenbeck), `wrapper_kwargs`
# (options of learners.rl.wrap_for_sb3), `env_kwargs` (gym.make keyword arguments). A learning rate written as
# "lin_3.0e-4" decays linearly to zero, as in the zoo.
#
# Why these values. One trial is one episode and the policy acts before anything is measured, so on a fixed
# task this is a continuous-armed bandit: gamma is irrelevant (every transition is terminal; 0 says so) and
# the replay buffer holds every trial ever run (20,000 trials fit). The reward is -log10(J/J_fb), about
# 0 (feedback only) to 8.4 (the default stage's basis optimum). Otherwise these are SB3's defaults (what a
# user gets without tuning) with learning_starts raised from 100 to 500 random trials, gradient_steps -1 (one
# gradient step per trial whatever --n-envs is), and a buffer sized for the trial budget.
# SAC was tuned lightly, on the default task itself (no held-out task, which favours SAC): three 3,000-trial
# runs, seed 0. SB3 defaults: deterministic-policy cost 0.27 x feedback-only at 2,750 trials; target_entropy
# -35 alone: 0.26 x; target_entropy -35 with learning_rate 1e-3: 0.002-0.013 x from 2,500 trials. The last
# is used. TD3 and PPO are untuned.
#
# ratff_gym/IterativeTuning-v0 (`train-rl --env iterative`): one episode is one task of ten trials on a new stage
# of the random family (training plant seeds 0-99,999; `plant_seeds: {start, stop}` is a range), a random move,
# noise 1e-8 m; wrapped by learners.rl_iterative.IterativeFeatures (features of the last trial, an action that
# steps the search coordinates; `wrapper_kwargs` are learners.rl_features.FeatureOptions). The policy acts
# nine times per task and a step's value shows in the following trials, so gamma is 0.9 (a horizon of about
# the task). SAC: SB3's target entropy and learning rate, a smaller network and batch than above so that a
# gradient step costs less than a trial on a loaded two-core machine; PPO: 512 steps (about 57 tasks) per
# update and an initial exploration std of 0.37 of the step box. Untuned: one run each.

sac:
  default:
    n_timesteps: 20000
    policy: MlpPolicy
    learning_rate: 1.0e-3
    target_entropy: -35.0   # -5 per action dimension of the default seven-parameter basis (SB3: -1 per dim)
    buffer_size: 100000
    learning_starts: 500
    batch_size: 256
    tau: 0.005
    gamma: 0.0
    train_freq: 1
    gradient_steps: -1
    ent_coef: auto
    policy_kwargs:
      net_arch: [256, 256]
  ratff_gym/FlexibleStage-v0:
    wrapper_kwargs:
      mass_range: [1.0, 100.0]
      resonance_range_hz: [50.0, 1000.0]
  ratff_gym/IterativeTuning-v0:
    n_timesteps: 15000
    learning_rate: 3.0e-4
    target_entropy: -7.0    # SB3's default, -1 per action dimension (the seven-parameter basis)
    learning_starts: 1000
    batch_size: 128
    gamma: 0.9
    gradient_steps: 1
    policy_kwargs:
      net_arch: [128, 128]
    env_kwargs:
      stage: random
      reference: random
      noise_std: 1.0e-8
      trials: 10
      plant_seeds: {start: 0, stop: 100000}
      disable_env_checker: true
    wrapper_kwargs:
      step_scale: 3.0
      mass_factor: 3.0

td3:
  default:
    n_timesteps: 20000
    policy: MlpPolicy
    learning_rate: 1.0e-3
    buffer_size: 100000
    learning_starts: 500
    batch_size: 256
    tau: 0.005
    gamma: 0.0
    train_freq: 1
    gradient_steps: -1
    noise_type: normal
    noise_std: 0.1
    policy_kwargs:
      net_arch: [256, 256]
  ratff_gym/FlexibleStage-v0:
    wrapper_kwargs:
      mass_range: [1.0, 100.0]
      resonance_range_hz: [50.0, 1000.0]
  ratff_gym/IterativeTuning-v0:
    n_timesteps: 30000
    learning_rate: 3.0e-4
    learning_starts: 1000
    gamma: 0.9
    gradient_steps: 1
    env_kwargs:
      stage: random
      reference: random
      noise_std: 1.0e-8
      trials: 10
      plant_seeds: {start: 0, stop: 100000}
      disable_env_checker: true
    wrapper_kwargs:
      step_scale: 3.0
      mass_factor: 3.0

ppo:
  default:
    n_timesteps: 20000
    policy: MlpPolicy
    learning_rate: 3.0e-4
    n_steps: 256          # trials per environment per update
    batch_size: 64
    n_epochs: 10
    gamma: 0.0
    gae_lambda: 1.0
    ent_coef: 0.0
    clip_range: 0.2
    policy_kwargs:
      net_arch: [64, 64]
  ratff_gym/FlexibleStage-v0:
    wrapper_kwargs:
      mass_range: [1.0, 100.0]
      resonance_range_hz: [50.0, 1000.0]
  ratff_gym/IterativeTuning-v0:
    n_timesteps: 20000
    n_steps: 512          # about 57 tasks per update
    batch_size: 128
    n_epochs: 10
    gamma: 0.9
    gae_lambda: 0.95
    policy_kwargs:
      net_arch: [64, 64]
      log_std_init: -1.0  # initial exploration std 0.37 of the [-1, 1] step box (SB3: 1.0, mostly clipped)
    env_kwargs:
      stage: random
      reference: random
      noise_std: 1.0e-8
      trials: 10
      plant_seeds: {start: 0, stop: 100000}
      disable_env_checker: true
    wrapper_kwargs:
      step_scale: 3.0
      mass_factor: 3.0
