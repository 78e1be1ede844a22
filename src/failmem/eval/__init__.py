"""The evaluation protocol, its metrics and plots, and the scripted reference agents."""
