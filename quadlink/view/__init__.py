"""The fleet's web view: one page (``static/``) served by ``server``, fed live by
``quadlink fly`` (``publisher``: a child process, off the control path) or with a whole log by
``quadlink replay --view``. Read-only: nothing a browser sends reaches a vehicle."""
