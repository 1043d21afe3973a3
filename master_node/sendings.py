"""Which answer to a goal the master acts on, when a goal may be sent more than once. Pure.

A goal whose server has not answered in time is sent again (the server may have gone away with
it). The earlier sending's answer can still come afterwards, and the two answers can disagree:
a server that was not serving refuses the first, the second is accepted and dispenses. So an
acceptance is acted on whichever sending it answers, and a refusal only when no sending of that
dose is still unanswered or about to go out again: a refusal taken at once would record "refused"
for a dose that another sending is dispensing. The device nodes answer a dose id they have run
with that run's outcome (shelf_weigher_node.sequence), so a second acceptance dispenses nothing.
"""
FOLLOW, REFUSED, IGNORE = "follow", "refused", "ignore"


class GoalSendings:
    def __init__(self):
        self._awaiting: dict = {}  # dose_id -> (goal, when last sent), until a sending is accepted
        self._unanswered: dict[str, int] = {}  # dose_id -> sendings without an answer yet
        self._followed: set[str] = set()  # doses whose accepted goal the master follows
        self._ended: set[str] = set()  # recorded doses with sendings still unanswered
        self._goals: dict = {}  # dose_id -> goal, from its first sending until it is recorded

    def sent(self, goal, now: float) -> None:
        self._goals[goal.dose_id] = goal
        self._awaiting[goal.dose_id] = (goal, now)
        self._unanswered[goal.dose_id] = self._unanswered.get(goal.dose_id, 0) + 1

    def overdue(self, now: float, timeout_s: float) -> list:
        """Goals unanswered for timeout_s since last sent: the caller sends each again."""
        late = [goal for goal, when in self._awaiting.values() if now - when > timeout_s]
        for goal in late:
            del self._awaiting[goal.dose_id]
        return late

    def answered(self, dose_id: str, accepted: bool) -> str:
        """What to do with one sending's answer: FOLLOW its result, record it REFUSED, or IGNORE it."""
        left = self._unanswered.get(dose_id, 0) - 1
        if left > 0:
            self._unanswered[dose_id] = left
        else:
            self._unanswered.pop(dose_id, None)
        if dose_id in self._followed or dose_id in self._ended:
            if left <= 0:
                self._ended.discard(dose_id)
            return IGNORE
        if accepted:
            self._followed.add(dose_id)
            self._awaiting.pop(dose_id, None)
            return FOLLOW
        if left > 0 or dose_id not in self._awaiting:  # another answer is still to come
            return IGNORE
        del self._awaiting[dose_id]
        return REFUSED

    def in_progress(self) -> dict:
        """Doses sent and not yet recorded (awaiting an answer, or accepted and awaiting a
        result): dose_id -> goal. Safe to call from another thread than the one that sends and
        answers: each copy is one step under the GIL."""
        goals = dict(self._goals)
        return {dose_id: goals[dose_id] for dose_id in set(self._awaiting) | set(self._followed) if dose_id in goals}

    def finished(self, dose_id: str) -> None:
        """The dose is recorded: answers still to come for it are ignored."""
        self._followed.discard(dose_id)
        self._awaiting.pop(dose_id, None)
        self._goals.pop(dose_id, None)
        if self._unanswered.get(dose_id, 0) > 0:
            self._ended.add(dose_id)


class StopWait:
    """Which goals in progress a stopping master still waits for: all but those whose server has
    been gone from the graph for gone_s (their device died; no answer will come)."""

    def __init__(self, gone_s: float):
        self.gone_s = gone_s
        self._gone_since: dict[str, float] = {}  # queue -> when its server was first seen gone
        self._given_up: set[str] = set()

    def still_waiting(self, in_progress: dict, server_ready, now: float) -> tuple[dict, set[str]]:
        """(the goals still waited for, dose_id -> goal; the doses given up on by this call),
        given GoalSendings.in_progress() and server_ready(queue)."""
        left = {dose_id: goal for dose_id, goal in in_progress.items() if dose_id not in self._given_up}
        for queue in {goal.queue for goal in left.values()}:
            if server_ready(queue):
                self._gone_since.pop(queue, None)
            else:
                self._gone_since.setdefault(queue, now)
        gone = {dose_id for dose_id, goal in left.items()
                if now - self._gone_since.get(goal.queue, now) >= self.gone_s}
        self._given_up |= gone
        return {dose_id: goal for dose_id, goal in left.items() if dose_id not in gone}, gone
