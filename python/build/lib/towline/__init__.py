"""towline from Python: launch a server, read its spec, drive episodes.

>>> import towline
>>> with towline.launch() as server:
...     env = towline.pettingzoo.parallel_env(server, robots=2, seed=1)
...     observations, infos = env.reset(seed=1)
"""

from towline import grids, pettingzoo, vector
from towline.client import Client, Spec
from towline.server import Server, launch

__all__ = ["Client", "Server", "Spec", "grids", "launch", "pettingzoo", "vector"]
