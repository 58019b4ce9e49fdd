"""Identify the arm from its own sensors (`wirearm calibrate`): fit points, the statics fit
with uncertainties, and the offline fit to measured backbone shapes."""
