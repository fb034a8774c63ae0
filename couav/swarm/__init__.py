"""Fleet API, task files and their validation, handing a task to the agents (the step barrier and
the cooperation services run in the agents, `couav.agent`)."""
