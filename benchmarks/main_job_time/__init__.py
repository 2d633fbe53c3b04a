"""``python -m benchmarks.main_job_time``: the study
`pneumatic_gym.studies.main_job_time` (``pneumatic-gym main-job-time``)."""
