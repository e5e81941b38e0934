"""SAS — Search with the Action Set (Zhou, Zeng et al., ECML-PKDD 2021) as an L2RPN submission.

Codalab calls ``make_agent(env, this_directory_path)``; the model folder whose grid signature matches ``env``
is loaded (the env's name is not used: Codalab names its folder arbitrarily).
"""

from .loader import make_agent

__all__ = ["make_agent"]
