"""Names the application (:mod:`app`) and the experiments use beside the public API of
:mod:`optim`: plumbing of sharded fits and formatting. They may change without notice."""

from ._memory import gib as gib
from ._sharding import check_same_everywhere as check_same_everywhere
