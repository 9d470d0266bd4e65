"""Active object exploration (issue 16; paper: "Active Visual Learning for Robots with Dueling Deep
Q-Networks and Transformer Encoders"): PyBullet homes with furniture, views from the robot's depth
camera on a grid of free floor (homes.py, dataset.py), a detector stand-in and mAP (detector.py,
map_eval.py), frozen PointNet++ view features (pointnet2.py), per-split view tables
(pipeline.py) and the env the policy trains in (env.py, rewards.py). views.py holds the two data
types the pieces exchange."""
