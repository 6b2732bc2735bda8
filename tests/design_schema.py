"""DESIGN §6's summary.json schema, written out independently of the code that produces it."""

SUMMARY_KEYS = {"n_scenarios", "config", "policies", "paired"}
POLICY_KEYS = {
    "episodes",
    "collisions",
    "success_rate",
    "time_to_goal_s",
    "makespan_s",
    "attention_radius_m",
    "interaction_fraction",
    "data_kBps",
    "solves",
    "fallbacks",
    "safety_overrides",
    "planner_cpu_ms_per_s",
}
PAIRED_METRICS = {"time_to_goal_s", "data_kBps", "planner_cpu_ms_per_s"}
