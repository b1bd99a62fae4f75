"""The task ids and training variants train.py and the reports name: plain data, no imports,
so that a command line can say what it is about to do before it loads the model
(``cpa_gym_agents.tasks`` re-exports them beside the functions that build the tasks)."""

__all__ = [
    "EVALUATE_ENV_ID",
    "TRAIN_ENV_ID",
    "CEILING_ENV_ID",
    "HELDOUT_ENV_ID",
    "SCALEOUT_ENV_ID",
    "TRAINING_ENV_KWARGS",
    "SOLVE_ENV_IDS",
]

#: What evaluation, videos and the episode runners ride when neither the command nor the
#: policy's run names a task.
EVALUATE_ENV_ID = "CPABicycle-v0"
#: What ``python train.py`` trains without ``--env``: the whole speed range, on course.
TRAIN_ENV_ID = "CPABicycleFullRange-v1"
#: What the optimal-control ceilings (roll, states) and the MPC tuning solve on by default.
CEILING_ENV_ID = "CPABicycleFullRange-v1"
#: The task the held-out bicycles are ridden on by default.
HELDOUT_ENV_ID = "CPABicycleFullRange-v1"
#: What a Ray Tune sweep and RLlib PPO train when no task is named.
SCALEOUT_ENV_ID = "CPABicycle-v0"
# : The tasks whose speed range holds the full-range grid, so that
# ``cpa_gym_agents.training.solved``'s targets : are defined for them (train.py checks them during
# training on ``TRAIN_ENV_ID``).
SOLVE_ENV_IDS = ("CPABicycleFullRange-v1", "CPABicycleFullRange-v0")

#: The training variant of each -v1 task, train.py's ``--env-kwargs`` when none is given
#: (``--env-kwargs '{}'`` trains on the task itself): the first half of each episode holds
#: the heading at reset, at 5 s a new command within +-45 deg arrives, so a policy learns to
#: hold and to turn (a command every 2 s within +-60 deg asked for turns that take longer
#: than 2 s at low speed, and trained slower); for the full-range task also 25 deg starts.
#: Evaluation is always on the registered task.
TRAINING_ENV_KWARGS = {
    "CPABicycle-v1": {
        "heading_command": "random",
        "heading_interval": 5.0,
        "heading_range": 0.785398,
    },
    "CPABicycleFullRange-v1": {
        "init_roll": 0.436332,
        "heading_command": "random",
        "heading_interval": 5.0,
        "heading_range": 0.785398,
    },
    # and for the realistic task the levels drawn per episode around the task's own (0-2
    # steps of delay, 10-50 ms of lag, 10-40 N m/s), pushes up to 30 N, 10 deg starts
    "CPABicycleRealistic-v1": {
        "init_roll": 0.174533,
        "heading_command": "random",
        "heading_interval": 5.0,
        "heading_range": 0.785398,
        "action_delay": 0,
        "actuator_tau": None,
        "torque_rate_limit": None,
        "action_delay_range": [0, 2],
        "actuator_tau_range": [0.01, 0.05],
        "torque_rate_limit_range": [10.0, 40.0],
        "push_force": 30.0,
    },
}
