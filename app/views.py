"""The lab's camera views (world frame, z up), shared by the tabs and the recordings."""

#: One scene: the table from the robot's front-right, the goal range in the middle.
DEFAULT = {"position": (2.15, 0.05, 1.05), "look_at": (1.3, 0.75, 0.425)}
#: Compare: both tables (the second one 1.6 m along +y), left of the GUI panel.
SIDE_BY_SIDE = {"position": (2.95, 1.9, 1.45), "look_at": (1.3, 1.9, 0.425)}
