"""Stage glue for the Snakemake workflow: config, DAG, chunking, cluster resources, stage
logging."""
