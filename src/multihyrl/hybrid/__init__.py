"""The MultiHyRL construction (Sec. 4.2-4.5): critical points, overlapping sets, supervisor."""
