# Default Snakemake settings for this workflow (picked up automatically from profiles/default).
rerun-incomplete: true      # a job interrupted mid-write is re-run (artifacts are atomic anyway)
show-failed-logs: true      # print a failed job's log, whose last line names the bad input
printshellcmds: true
