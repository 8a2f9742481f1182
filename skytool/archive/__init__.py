"""Archives: one command over many images, on a local Dask cluster or a remote one.

:mod:`.inputs` turns files, globs and folders into the list of images and finds each one's time;
:mod:`.engine` runs tasks over chunks of them with ``dask.distributed`` (retries when a worker dies,
progress from the finished tasks); :mod:`.table` writes and reads the table of results (CSV or
Parquet) that pandas and pvlib read; :mod:`.classify` is the per-image work of ``skytool classify``
over an archive, with its resumable outputs.
"""
