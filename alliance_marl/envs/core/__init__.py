"""Core simulation: numpy only, no gymnasium or pettingzoo imports."""
