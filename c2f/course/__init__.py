"""The classroom edition of the notebook series: the nbgrader course (student release, instructor
version, autograding) and the course site, a static book of the executed notebooks."""
