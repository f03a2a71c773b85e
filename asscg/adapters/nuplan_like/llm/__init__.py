"""A language model as the nuplan_like slow planner: the scene as a prompt (``prompt``), the JSON answer grammar
(``grammar``), the planner that asks a chat backend and encodes its answer into the deliberative planner's 32-d
guidance latent (``planner``), and the built-in driving LM distilled from the deliberative planner (``driving_lm``,
``distill``). See docs/llm_slow_planner.md."""
