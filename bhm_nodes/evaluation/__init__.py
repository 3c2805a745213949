"""Judging estimates and predictions: accuracy and prognostic metrics, the offline evaluation of a
recording (`offline`) and the summary of a recorded run (`bag_summary`). No ROS."""
