"""dcling_jax.navigation"""

LOCALIZATIONS = ("learned", "ground_truth")  # how `topomap.Navigator` finds the robot's node (here: no jax import)
