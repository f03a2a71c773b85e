"""Language-model slow planners, independent of any benchmark: chat backends (an OpenAI-compatible server through
the official ``openai`` client, a local ``transformers`` checkpoint directory), the causal-LM runner they share and
an OpenAI-compatible server (``asscg serve-slow``).

Everything here needs the ``llm`` extra (``pip install asscg[llm]``); its modules import ``openai``,
``transformers``, ``fastapi`` and ``uvicorn`` only inside the functions that use them, so ``import asscg.llm`` (and
the rest of the package) works without it. Nothing is downloaded: local checkpoints load with
``local_files_only=True`` and ``HF_HUB_OFFLINE=1``.
"""
