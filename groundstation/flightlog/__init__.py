"""The flight log: MCAP files of every flight, and what is read back from them.

The log's channels and schemas (:mod:`~groundstation.flightlog.schema`), the
recorder that writes them, the reader, ``replay`` (Table I from a log, a log
re-run through a fresh controller) and the plots.
"""
