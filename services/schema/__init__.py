"""Payloads of every pft topic: one frozen msgspec Struct per payload, one :func:`decode`, one :func:`encode`.

``decode(data, StateMessage)`` checks types and constraints in msgspec's typed
decode and the meaning in each Struct's ``__post_init__``; a bad payload raises
:class:`PayloadError` naming the field (``state.effector.q: expected 4 numbers, got 3``).
Key expressions are built by :mod:`services.keys`; the README (section "Topics and
payloads") lists every topic with an example and is held to ``msgspec.json.schema``
of these Structs (tests/test_readme_payloads.py).
"""

from pft.codec import PayloadError

from .base import VERSION, Message, decode, encode
from .learn import (PLAN_STATUSES, LearnPlanReply, LearnPlanRequest, LearnReply, LearnRequest, PlanTrialMessage,
                    ProgressMessage, Votes)
from .node import ErrorReply, Stats
from .library import Ack, ChangeNotice, DemosMessage, TaskMessage
from .robot import (EPISODE_COMMANDS, EpisodeMessage, LikelihoodsEncoder, LikelihoodsMessage, PlanMessage,
                    StateMessage, StatusMessage, TubesMessage, decode_state)

PAYLOADS = (StateMessage, StatusMessage, EpisodeMessage, LikelihoodsMessage, TubesMessage, TaskMessage,
            DemosMessage, ChangeNotice, Ack, LearnRequest, LearnReply, ProgressMessage, LearnPlanRequest,
            LearnPlanReply, Stats, ErrorReply, PlanMessage)
