"""gaitlab: data-driven geometric gait analysis (Bittner, Hatton & Revzen 2018)."""
