"""The MT-ASP learning core, independent of Cogment.

* ``networks``: PolicyNet / CriticNet from a TaskSpec (``make_networks``);
* ``td3``: the TD3 update and its pieces; ``replay``: uniform ring buffers;
* ``rewards``: R_T and R_S; ``agents``: phases -> transitions, one agent's learner;
* ``learner``: ``MTASPLearner`` (rollouts in, updates, weights out);
* ``policy``: the inference-only ``Policy`` actors run; ``weights``: safetensors I/O;
* ``stacked``: N agents' TD3 updates as one batched computation; ``allocator``: the malloc
  thresholds that keep its activations from page-faulting.

See ``docs/learning.md`` for the design and where it departs from the paper.
"""
