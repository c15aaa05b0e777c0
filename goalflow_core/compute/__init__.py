"""How the planner uses this machine's CPUs: readings of what other work takes (`cpu_share`) and the thread count
each plan gets from them (`thread_policy`)."""
