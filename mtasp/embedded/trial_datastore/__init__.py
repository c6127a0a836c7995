"""The embedded Cogment trial datastore: trials' samples, logged by the orchestrator, read back.

samples.py    a datalog sample -> a stored trial sample; the actor/field filter
store.py      the trials and samples: the memory store (bounded) or the file store
server.py     ``TrialDatastoreSP`` and ``DatalogSP`` servicers, ``serve``
options.py    ``mtasp services trial_datastore``: the official flags and environment variables
transfer.py   the export/import file format of ``cogment client trial_datastore``
"""
