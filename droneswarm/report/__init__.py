"""Run outputs for people: the map picture and the summary tables."""
