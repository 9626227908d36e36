from riskcvar.plan.run import main

main()
