"""Background jobs: a job row with its progress (`progress`), the check that a session has no active job
(`active`), where jobs run (`queue.JobQueue`: the in-process `runner.JobRunner`, or the task queue kept
apart in `contrib.procrastinate`, which dispatches the use cases' jobs and so sits above the services).

Nothing here but `contrib` imports the services or procrastinate.
"""
