"""Signal processing on time series: resampling to the working rate."""
