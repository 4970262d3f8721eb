"""The version of verify's rules, apart from verify itself so that reading a record of it imports nothing.

Raised whenever verify refuses more than it did: a record of an earlier verification (an installed
package's, `client/verified_record.py`) then no longer counts, and the package is verified in full again.
"""

VERIFY_RULES = 1
