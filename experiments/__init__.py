"""Experiments: the `ratff` command, the head-to-head comparison and the papers' figures.

Each experiment writes CSV files and PNG figures into an output folder and prints a summary table.
Imports run one way: experiments -> learners -> ratff_gym.
"""
