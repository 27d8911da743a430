"""Pure learners (MAML, PPO, Q-PPO, controller tuning, supervised fits); see DESIGN.md."""
