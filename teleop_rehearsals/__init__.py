"""Rehearsals on the simulated Spot: the paper's drug-lab mission with a scripted (or
human) operator, and the docs' screenshots made from the real stack."""
