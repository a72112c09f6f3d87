"""Datasets: University-1652, SUES-200 and the simulator's pair dataset, plus depth sources."""
